"""mocap-retrieval's plugin layer: the `Motion` type, format readers, and plugin discovery.

The public names a plugin author or a script needs are re-exported here; the modules behind
them (`mocap_retrieval.plugins.api`, `...registry`, one module per built-in format) may be
reorganised.

>>> from mocap_retrieval.plugins import read_motion, CANONICAL_JOINTS
>>> len(CANONICAL_JOINTS)
24
"""

from ._progress import Progress, progress
from ._sample import SAMPLE_DATA
from ._walk import PathOutsideRootsError, motion_files
from .api import (
    API_VERSION,
    CANONICAL_JOINTS,
    CANONICAL_PARENTS,
    JOINT_DESCRIPTIONS,
    MIRROR_JOINTS,
    FeatureType,
    FeatureUnavailableError,
    FormatReader,
    MissingJointError,
    MissingSkeletonError,
    Motion,
    MotionFormatError,
    SkeletonMismatchError,
    SourceSkeleton,
    TruncatedFileError,
    UnsupportedFormatError,
    humerus_length,
    mirror_joint_name,
)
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
    "API_VERSION",
    "CANONICAL_JOINTS",
    "CANONICAL_PARENTS",
    "COMMANDS",
    "FEATURE_TYPES",
    "FORMATS",
    "JOINT_DESCRIPTIONS",
    "MIRROR_JOINTS",
    "SAMPLE_DATA",
    "FeatureType",
    "FeatureUnavailableError",
    "FormatReader",
    "MissingJointError",
    "MissingSkeletonError",
    "Motion",
    "MotionFormatError",
    "PathOutsideRootsError",
    "PluginInfo",
    "PluginLoadError",
    "Progress",
    "Registry",
    "SkeletonMismatchError",
    "SourceSkeleton",
    "TruncatedFileError",
    "UnsupportedFormatError",
    "find_reader",
    "get_reader",
    "humerus_length",
    "mirror_joint_name",
    "motion_files",
    "progress",
    "read_motion",
]
