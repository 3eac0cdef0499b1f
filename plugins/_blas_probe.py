"""numba's BLAS probe made cheap: its one extension module loaded alone, not all of scipy.linalg.

Contract
--------
`install()` (called as this package is imported) puts a finder first on ``sys.meta_path``
that waits for numba's ``numba.np.arraymath``, the module that probes; it loads nothing
itself, so a process that runs no kernel pays nothing. Just before that module is imported,
the finder fires, once, and `preload_cython_blas()` loads the extension module
``scipy.linalg.cython_blas`` by itself, under its own name, unless scipy.linalg or it is
imported already. When the real ``scipy.linalg`` package is imported later, the module is
set as its ``cython_blas`` attribute, as a normal import would have left it. Anything that
does not go as expected (no scipy, another layout of its files) leaves the import system as
it was: numba then imports scipy.linalg itself, as without this module. A finder that has
fired stays on ``sys.meta_path``, finding nothing: the import machinery walks that list
while it asks each finder, so one that removed itself would make it skip the next.

Why: numba's CPU target, set up by the first cached kernel a process loads, probes for a BLAS
with ``import scipy.linalg.cython_blas`` (`numba.np.linalg.ensure_blas`, at the import of
`numba.np.arraymath`). That import runs scipy.linalg's ``__init__`` first, which imports most
of scipy.linalg and scipy's array-API layer: 0.13-0.22 s of CPU in every process, every
`mocap` command that runs a kernel, and every child a service or pool starts. The extension
module alone loads in 3-5 ms. Numba's kernels fetch BLAS functions from it by that module
name (``__pyx_capi__``), which is the same module object either way.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from types import ModuleType
from typing import Any

__all__ = ["install", "preload_cython_blas"]

_NAME = "scipy.linalg.cython_blas"
_PROBER = "numba.np.arraymath"


def install() -> None:
    """Preload the BLAS module just before numba's probe imports it (module docstring); once
    a process, and not when the probe has run already."""
    if _PROBER in sys.modules or any(isinstance(f, _BeforeProbe) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _BeforeProbe())


class _BeforeProbe(importlib.abc.MetaPathFinder):
    """Runs `preload_cython_blas` when numba's probing module is about to be imported, once;
    finds nothing itself."""

    fired = False

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> None:
        if fullname == _PROBER and not self.fired:
            self.fired = True
            preload_cython_blas()
        return None


def preload_cython_blas() -> ModuleType | None:
    """Load ``scipy.linalg.cython_blas`` alone (module docstring); the module, or None when it
    was left to a normal import."""
    if _NAME in sys.modules or "scipy.linalg" in sys.modules:
        return None
    try:
        spec = importlib.util.find_spec("scipy")
        if spec is None or not spec.submodule_search_locations:
            return None
        folder = os.path.join(next(iter(spec.submodule_search_locations)), "linalg")
        ext = next((os.path.join(folder, "cython_blas" + s)
                    for s in importlib.machinery.EXTENSION_SUFFIXES
                    if os.path.isfile(os.path.join(folder, "cython_blas" + s))), None)  # fmt: skip
        if ext is None:
            return None
        blas_spec = importlib.util.spec_from_file_location(_NAME, ext)
        if blas_spec is None or blas_spec.loader is None:
            return None
        module = importlib.util.module_from_spec(blas_spec)
        sys.modules[_NAME] = module
        try:
            blas_spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(_NAME, None)
            raise
    except Exception:  # left to numba's own import
        return None
    sys.meta_path.insert(0, _AttachToLinalg(module))
    return module


class _AttachToLinalg(importlib.abc.MetaPathFinder):
    """Sets the preloaded module as ``scipy.linalg.cython_blas`` when scipy.linalg is
    imported, once."""

    fired = False

    def __init__(self, module: ModuleType) -> None:
        self.module = module

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
        if fullname != "scipy.linalg" or self.fired:
            return None
        self.fired = True
        spec = importlib.util.find_spec(fullname)  # the other finders' (this one has fired)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _Attaching(spec.loader, self.module)
        return spec


class _Attaching(importlib.abc.Loader):
    """The real loader of scipy.linalg, then the attribute."""

    def __init__(self, loader: Any, module: ModuleType) -> None:
        self.loader, self.module = loader, module

    def create_module(self, spec: Any) -> Any:
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        # the package's own loader, as a normal import leaves it (resources are found by it)
        module.__loader__ = self.loader
        if module.__spec__ is not None:
            module.__spec__.loader = self.loader
        self.loader.exec_module(module)
        module.cython_blas = self.module  # type: ignore[attr-defined]
