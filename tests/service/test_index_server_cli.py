"""``mocap index --server ADDR PATHS``: what it refuses before sending anything (the flags of
a local database). Real ``mocap`` processes; nothing listens at 127.0.0.1:1."""

from __future__ import annotations

import json
import subprocess

import pytest

from .conftest import CMU, mocap

NOWHERE = "127.0.0.1:1"


def _error(r: subprocess.CompletedProcess) -> dict[str, str]:
    """The JSON error line of a failed ``mocap ... --json``."""
    assert "Traceback" not in r.stderr, r.stderr
    return dict(json.loads(r.stderr.strip().splitlines()[-1])["error"])


@pytest.mark.parametrize(
    ("flag", "told"),
    [
        (["--feature-set", "table1.toml"], "--feature-set is for a new local database: with "
                                           "--server the service evaluates the feature set"),
        (["--shards", "2"], "--shards is for a local database: with --server the service "
                            "keeps its own shards"),
    ],
    ids=["feature-set", "shards"],
)  # fmt: skip
@pytest.mark.parametrize("extra", [[], ["--cluster", "local:1"]], ids=["upload", "cluster"])
def test_flags_of_a_local_database_with_a_server_are_refused(
    flag: list[str], told: str, extra: list[str]
) -> None:
    # they would be ignored (the service has its feature set and shards): refused as --jobs
    # is, before the service is called
    r = mocap("index", str(CMU), "--server", NOWHERE, *flag, "--json", "--timeout", "5", *extra,
              check=False, timeout=60)  # fmt: skip
    assert r.returncode == 1 and r.stdout == "", r.stderr
    error = _error(r)
    assert error["reason"] == "MALFORMED_REQUEST", error
    assert error["message"].startswith(told), error
    assert "UNAVAILABLE" not in r.stderr
