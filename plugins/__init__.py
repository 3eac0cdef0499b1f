"""mocap-retrieval's plugin layer: the `Motion` type, format readers, and plugin discovery.

The public names a plugin author or a script needs are re-exported here; the modules behind
them (`mocap_retrieval.plugins.api`, `...registry`, one module per built-in format) may be
reorganised.

>>> from mocap_retrieval.plugins import read_motion, CANONICAL_JOINTS
>>> len(CANONICAL_JOINTS)
24
"""

from ._import_name import check_import_name

check_import_name(__name__, "plugins")

from ._blas_probe import install as _install_blas_probe

_install_blas_probe()  # numba's BLAS probe without all of scipy.linalg (_blas_probe)

# the plugin API's public names are listed once, in api.__all__ (re-exported below)
from . import api
from ._progress import Progress, progress
from ._sample import SAMPLE_DATA
from ._walk import PathOutsideRootsError, motion_files
from .api import *  # noqa: F403
from .registry import (
    COMMANDS,
    FEATURE_TYPES,
    FORMATS,
    PluginInfo,
    PluginLoadError,
    Registry,
    find_reader,
    get_reader,
    read_motion,
)

__all__ = [
    "COMMANDS",
    "FEATURE_TYPES",
    "FORMATS",
    "SAMPLE_DATA",
    "PathOutsideRootsError",
    "PluginInfo",
    "PluginLoadError",
    "Progress",
    "Registry",
    "find_reader",
    "get_reader",
    "motion_files",
    "progress",
    "read_motion",
]
__all__ += api.__all__
