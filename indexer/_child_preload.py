"""Imported by the isolation fork server (`isolate`): loads the readers' kernels once.

A module of its own because a ``forkserver`` context preloads modules by name
(``set_forkserver_preload``): importing this one runs `_warmup.warm_readers` in the fork
server, so every child it forks for an uploaded file or an example file starts with the
reader, kinematics and feature kernels loaded (each child loaded them itself before: 0.5-0.8
s a file). Nothing here may raise: a failed warm-up only leaves the children to load their
kernels, as before.
"""

from __future__ import annotations

__all__: list[str] = []

try:
    from ._warmup import warm_readers

    warm_readers()
except Exception:  # the fork server must start whatever happens here
    pass
