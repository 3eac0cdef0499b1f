"""`indexer.isolate`: the children that read untrusted files start warm (the fork server
loaded the readers' and features' kernels and imported the modules they run)."""

from __future__ import annotations

import sys
import types

import pytest
from mocap_retrieval.indexer import isolate

#: Evaluated in an isolated child: how many compiled signatures each kernel has there
#: before the child has read anything (`eval` travels by reference, as any builtin).
_PROBE = (
    "[len(getattr(__import__(m, fromlist=['_']), k).overloads) for m, k in ("
    "('mocap_retrieval.plugins._amc', '_scan_bytes'),"
    "('mocap_retrieval.plugins._kinematics', '_njit_fk'),"
    "('mocap_retrieval.plugins._kinematics', '_njit_euler'))]"
)


def test_an_isolated_child_starts_with_the_readers_kernels_loaded() -> None:
    isolate.start_fork_server()
    got = isolate.run_isolated(eval, _PROBE)
    assert all(n >= 1 for n in got), got  # inherited from the fork server, none loaded here
    # and the modules an upload's task needs are there already
    assert isolate.run_isolated(eval, "'mocap_retrieval.indexer.shard_store' in __import__"
                                      "('sys').modules")  # fmt: skip


def test_the_fork_server_preloads_our_main_module_only(monkeypatch: pytest.MonkeyPatch) -> None:
    # every child re-runs the main module's body (multiprocessing does): a server of ours run
    # with -m has its imports in the fork server; a program of someone else's is not imported
    def main_named(name: str | None) -> None:
        fake = types.ModuleType("__main__")
        fake.__spec__ = None if name is None else types.SimpleNamespace(name=name)  # type: ignore[assignment]
        monkeypatch.setitem(sys.modules, "__main__", fake)

    main_named("mocap_retrieval.indexer.rpc.shard_server")
    assert isolate._preload() == ["mocap_retrieval.indexer.rpc.shard_server", *isolate._PRELOAD]
    main_named("someones_tool")
    assert isolate._preload() == isolate._PRELOAD
    main_named(None)  # a script run by its path
    assert isolate._preload() == isolate._PRELOAD
