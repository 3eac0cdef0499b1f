"""The docstring examples (``>>>``) of every module run and hold."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

PACKAGES = ("plugins", "indexer", "query_service", "viewer", "bench")


def _modules_with_examples() -> list[str]:
    out = []
    for pkg in PACKAGES:
        mod = importlib.import_module(f"mocap_retrieval.{pkg}")
        names = [mod.__name__] + [
            m.name for m in pkgutil.walk_packages(mod.__path__, prefix=f"{mod.__name__}.")
        ]
        for name in names:
            spec = importlib.util.find_spec(name)
            if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
                continue
            with open(spec.origin, encoding="utf-8") as fh:
                if ">>> " in fh.read():
                    out.append(name)
    return sorted(out)


MODULES = _modules_with_examples()


def test_some_modules_have_examples() -> None:
    assert len(MODULES) >= 3, MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
