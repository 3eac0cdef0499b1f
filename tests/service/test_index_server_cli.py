"""``mocap index --server ADDR PATHS``: what it refuses before sending anything (a service
that does not answer, the flags of a local database), and that a running service with
tokens is still sent the files. Real ``mocap`` processes; nothing listens at 127.0.0.1:1."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from .conftest import CMU, JJ_SPEC, SAMPLE_FILES, Served, make_database, mocap

NOWHERE = "127.0.0.1:1"


def _error(r: subprocess.CompletedProcess) -> dict[str, str]:
    """The JSON error line of a failed ``mocap ... --json``."""
    assert "Traceback" not in r.stderr, r.stderr
    return dict(json.loads(r.stderr.strip().splitlines()[-1])["error"])


@pytest.mark.parametrize("extra", [[], ["--cluster", "local:1"]], ids=["upload", "cluster"])
def test_no_service_at_the_address_is_one_refusal_up_front(extra: list[str]) -> None:
    # one refusal before any file is sent (was: every file listed failed, UNAVAILABLE, exit
    # 3), with the exit status and reason `mocap query --server` gives for the same address
    query = mocap("query", "--server", NOWHERE, json.dumps(JJ_SPEC), "--json", "--timeout", "5",
                  check=False, timeout=60)  # fmt: skip
    index = mocap("index", "--server", NOWHERE, str(CMU), "--json", "--timeout", "5", *extra,
                  check=False, timeout=60)  # fmt: skip
    assert index.returncode == query.returncode == 1, index.stderr
    assert index.stdout == ""  # no summary: nothing was done
    error, same = _error(index), _error(query)
    assert error["reason"] == same["reason"] == "SERVICE_UNAVAILABLE", (error, same)
    assert error["message"].startswith(f"--server: no service answers at {NOWHERE} (UNAVAILABLE: ")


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


def test_a_service_with_tokens_answers_the_check_and_takes_the_files(tmp_path: Path, serve) -> None:
    # the check is the health service, open without a token: a write token indexes as before
    db = make_database(tmp_path / "db", 1, [])
    (db / "service.toml").write_text('[tokens]\n"tok-write" = "write"\n')
    served = serve(db, shards=None)
    out = mocap("index", "--server", served.address, "--token", "tok-write", str(CMU), "--json")
    doc = json.loads(out.stdout)
    assert (doc["added"], doc["failed"]) == (4, []), doc


def test_a_call_past_its_deadline_is_told_so(tmp_path: Path, serve) -> None:
    # a call's own failure has a reason of its own, not INTERNAL (which is a bug's)
    served = serve(make_database(tmp_path / "db", 1, [CMU / "13_29.amc"]), shards=None)
    r = mocap("query", "--server", served.address, json.dumps(JJ_SPEC), "--json", "--timeout",
              "0.000001", check=False, timeout=60)  # fmt: skip
    error = _error(r)
    assert r.returncode == 1 and error["reason"] == "DEADLINE_EXCEEDED", error
    assert error["message"].startswith("DEADLINE_EXCEEDED: "), error
    ok = mocap("query", "--server", served.address, json.dumps(JJ_SPEC), "--json")
    assert json.loads(ok.stdout)["hits"]


def test_a_service_that_dies_mid_run_ends_it_and_a_rerun_sends_the_rest(tmp_path: Path) -> None:
    # the service is killed once the first file is stored: the run ends at the next file
    # with one refusal (was: every later file listed failed), naming where it stopped; the
    # file sent is stored, and the same call to a new service sends only the others
    from mocap_retrieval.query_service.client import Client, ServiceCallError

    db = make_database(tmp_path / "db", 1, [])
    files = list(SAMPLE_FILES)
    served = Served(db, None)  # not the fixture's: this one is killed

    def paths() -> Iterator[Path]:
        yield files[0]
        served.proc.kill()
        served.proc.wait(timeout=30)
        yield from files[1:]

    with Client(served.address, timeout_s=30) as client:
        with pytest.raises(ServiceCallError) as got:
            client.index(paths())
    err = got.value
    assert (err.status.name, err.reason) == ("UNAVAILABLE", "SERVICE_UNAVAILABLE"), err
    assert err.message.startswith(
        f"the run stopped at {files[1].name} (1 added, 0 skipped, 0 failed before it; rerun "
        "to send the rest): UNAVAILABLE"
    ), err.message
    again = Served(db, None)
    try:
        with Client(again.address, timeout_s=30) as client:
            out = client.index(files)
        assert (out["added"], out["skipped"], out["failed"]) == (len(files) - 1, 1, []), out
    finally:
        assert again.stop() == 0


def test_uploads_leave_the_services_stderr_clean(tmp_path: Path) -> None:
    # each upload is read in a child of the shard's fork server, which runs the server's
    # module body again (multiprocessing does); runpy warned of it on every child's stderr
    log = tmp_path / "serve.log"
    served = Served(tmp_path / "db", 2, log=log)
    try:
        out = mocap("index", "--server", served.address, str(CMU), "--json")
        assert json.loads(out.stdout)["added"] == len(SAMPLE_FILES)
    finally:
        assert served.stop() == 0
    text = log.read_text(errors="replace")
    assert "found in sys.modules" not in text, text[-2000:]
    assert "Traceback" not in text, text[-2000:]
