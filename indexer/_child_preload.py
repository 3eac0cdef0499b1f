"""Imported by the isolation fork server (`isolate`): loads the readers' kernels once.

A module of its own because a ``forkserver`` context preloads modules by name
(``set_forkserver_preload``): importing this one runs `_warmup.warm_readers` in the fork
server, so every child it forks for an uploaded file or an example file starts with the
reader, kinematics and feature kernels loaded (each child loaded them itself before: 0.5-0.8
s a file). Nothing here may raise: a failed warm-up only leaves the children to load their
kernels, as before.

Each child runs its parent's main module again as ``__mp_main__`` (multiprocessing's
``spawn.prepare``, for a server run with ``-m``), and that module is already imported here
(`isolate._preload`): runpy warns of it, on the service's stderr, once for every uploaded
file. The rerun is what multiprocessing means to do, so the children inherit a filter for
that one warning of runpy's about a module of ours.
"""

from __future__ import annotations

import warnings

__all__: list[str] = []

warnings.filterwarnings(
    "ignore",
    message=r"'mocap_retrieval\.[\w.]+' found in sys\.modules after import of package",
    category=RuntimeWarning,
    module="runpy",
)

try:
    from ._warmup import warm_readers

    warm_readers()
except Exception:  # the fork server must start whatever happens here
    pass
