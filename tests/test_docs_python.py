"""``docs/python.md`` runs: its examples are a doctest, from the repo root."""

from __future__ import annotations

import doctest
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_docs_python_examples_run(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # the examples name repo files relative to the root
    failed, attempted = doctest.testfile(
        str(REPO / "docs/python.md"), module_relative=False, optionflags=doctest.ELLIPSIS
    )
    assert attempted > 30 and failed == 0
