"""Local shards build their template columns as they start (``learned_columns_at_start``),
so that a first learned query finds them; the setting off, the first learned query builds
them, as embedded. A real service in this process (in-process shards) over the CMU sample."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from mocap_retrieval.indexer import template_scan
from mocap_retrieval.query_service._cli_service import Running, serve_plan
from mocap_retrieval.query_service.config import load_config

from .conftest import make_database


def _running(db: Path, at_start: str) -> Running:
    (db / "service.toml").write_text(
        f"[service]\nin_process_shards = true\nlearned_columns_at_start = {at_start}\n"
    )
    plan = serve_plan(db, None, db / "service.toml")
    return Running(plan.config, "127.0.0.1:0", plan.feature_set)


def _built(running: Running) -> list[bool]:
    out = []
    for shard in running.in_process.values():
        per = template_scan._CACHE.get(shard.store.shard, {})
        cols = per.get(10.0)
        out.append(cols is not None)  # kept only once built whole
    return out


def test_local_shards_build_their_columns_as_they_start(tmp_path: Path) -> None:
    db = make_database(tmp_path / "db", 2)
    with _running(db, "true") as running:
        assert len(running.in_process) == 2
        deadline = time.monotonic() + 60
        while not all(_built(running)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _built(running) == [True, True]
        for name, shard in running.in_process.items():
            cols = template_scan._CACHE[shard.store.shard][10.0]
            assert cols.generation == shard.store.shard.generation(), name
            assert len(cols.x) > 0


def test_with_the_setting_off_the_first_learned_query_builds_them(tmp_path: Path) -> None:
    db = make_database(tmp_path / "db", 1)
    threads = {t.name for t in threading.enumerate()}
    with _running(db, "false") as running:
        started = {t.name for t in threading.enumerate()} - threads
        assert not any(n.endswith("-learned-columns") for n in started), started
        assert _built(running) == [False]


def test_the_setting_is_a_boolean(tmp_path: Path) -> None:
    (tmp_path / "c.toml").write_text(
        '[service]\nlearned_columns_at_start = "yes"\n\n[[shards]]\nname = "a"\n'
        'address = "127.0.0.1:1"\n'
    )
    with pytest.raises(ValueError, match="learned_columns_at_start must be true or false"):
        load_config(tmp_path / "c.toml")
