"""Lazy re-exports for a package's ``__init__``: public names that load on first use.

A package lists ``public name -> submodule`` in a `LazyExports` and forwards its module
``__getattr__``/``__dir__`` to it, so importing the package costs nothing until a name is
used (``mocap`` commands that never touch the index do not compile its kernels; importing
``query_service`` does not import gRPC). A loaded name is stored in the package's globals,
so the second use is an ordinary attribute look-up. A module may re-export its siblings'
names the same way (``indexer.templates``: the modules that define them import it).

>>> from mocap_retrieval.indexer.lazy import LazyExports
>>> lazy = LazyExports("json", {"JSONDecoder": "decoder"})
>>> lazy.load("JSONDecoder").__name__
'JSONDecoder'
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Mapping
from typing import Any

__all__ = ["LazyExports"]


class LazyExports:
    """The lazy public names of package `package`.

    Parameters
    ----------
    package : str
        The package's ``__name__`` (or a module's, whose names then come from its siblings).
    exports : mapping of str to str
        Public name -> the submodule (relative to `package`; a module's: to its package)
        that defines it.
    """

    def __init__(self, package: str, exports: Mapping[str, str]) -> None:
        self.package = package
        self.exports = dict(exports)

    @property
    def names(self) -> list[str]:
        """The public names, sorted: the package's ``__all__``."""
        return sorted(self.exports)

    def load(self, name: str) -> Any:
        """Import `name` from its submodule and keep it in the package's globals.

        Raises
        ------
        AttributeError
            When `name` is not one of the package's public names.
        """
        module = self.exports.get(name)
        if module is None:
            short = self.package.rsplit(".", 1)[-1]
            raise AttributeError(f"module {short!r} has no attribute {name!r}")
        home = sys.modules[self.package]  # a package's __package__ is its own name
        value = getattr(importlib.import_module(f".{module}", home.__package__), name)
        setattr(home, name, value)
        return value

    def dir(self) -> list[str]:
        """The package's ``__dir__``: its globals and its public names."""
        return sorted(set(vars(sys.modules[self.package])) | set(self.exports))
