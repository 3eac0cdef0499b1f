"""Shared fixtures: where the repository and the large real-data collection are; the
property tests' settings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (seeded from each test): a test that
# fails once in twenty runs is a bug, and a failure found by a random draw had no rerun to
# show it again. No deadline: a loaded machine must not fail an example by its wall time.
settings.register_profile("mocap", derandomize=True, deadline=None)
settings.load_profile("mocap")

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("MOCAP_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's root folder."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real-data collection (../shared/data); skips the test when it is absent."""
    if not (SHARED_DATA / "inventory.csv").is_file():
        pytest.skip(
            f"the large real-data collection is absent (looked in {SHARED_DATA}; "
            "set MOCAP_SHARED_DATA to its folder)"
        )
    return SHARED_DATA
