"""Learned queries, annotation and labels through a real 2-shard service, against embedded.

One ``mocap serve`` process (two shard processes, then again with the two shards in its own
process: ``--in-process-shards``) serves a database of the bundled CMU sample in place; the
embedded `Database` reads the same folder. A jumping-jack template is learned from three
jacks of 13_29 (bits taken from the database, so no file is read twice) with 16_01 as the
negative. Every comparison is exact: ids, frames and costs.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mocap.query.v1 import query_pb2 as qpb
from mocap_retrieval.indexer import rpc
from mocap_retrieval.indexer.annotate import annotate
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.errors import MocapError
from mocap_retrieval.indexer.template_query import parse_query
from mocap_retrieval.indexer.templates import Clip, learn_template
from mocap_retrieval.plugins.cli import main
from mocap_retrieval.query_service.client import Client

from .conftest import Served

#: three jumping jacks of 13_29 (frames at 120 Hz) and the clip that must not match
JACKS = [(60, 192), (192, 324), (324, 456)]
LOWER = {"index": "lower", "features": ["F3", "F4"], "mask_shorter_than_s": 0.2}


@pytest.fixture(scope="module", params=[[], ["--in-process-shards"]],
                ids=["shard-processes", "in-process-shards"])  # fmt: skip
def setup(
    sample_db: Path, tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest
) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("learned-service")
    folder = tmp / "db"  # a copy: labels are stored in it, the session's database stays clean
    shutil.copytree(sample_db, folder)
    db = Database.open(folder)
    by_name = {Path(d.path).name: d for d in db.documents()}
    jj, neg = by_name["13_29.amc"], by_name["16_01.amc"]
    bits = db.bits(jj.doc)
    pos = [Clip(bits[a:b], jj.fps, f"13_29:{a}:{b}") for a, b in JACKS]
    q = learn_template(pos, db.feature_set, "jack",
                       negatives=[Clip(db.bits(neg.doc), neg.fps, "16_01")])  # fmt: skip
    learned = tmp / "jack.json"
    learned.write_text(json.dumps(q.to_json()))
    served = Served(folder, 2, request.param)
    client = Client(served.address, timeout_s=60.0)
    try:
        yield {"db": db, "folder": folder, "learned": learned, "client": client,
               "address": served.address, "docs": by_name}  # fmt: skip
    finally:
        client.close()
        db.close()
        assert served.stop() == 0


def _hits(result: Any) -> list[tuple[Any, ...]]:
    return [(h.doc, h.path, h.start_frame, h.end_frame, h.cost) for h in result.hits]


def _reason(run: Any, *args: Any, **kwargs: Any) -> str:
    with pytest.raises(MocapError) as info:
        run(*args, **kwargs)
    return str(info.value.reason)


def test_a_learned_query_gives_the_same_hits_embedded_and_through_the_service(
    setup: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    doc = json.loads(setup["learned"].read_text())
    embedded = setup["db"].query(doc)
    served = setup["client"].query(doc)
    assert embedded.hits, "no hits: the comparison would prove nothing"
    assert _hits(served) == _hits(embedded)
    assert served.total_hits == embedded.total_hits
    # the hits came from both shards, merged in the one order (cost, doc, frames)
    assert {h.shard for h in served.hits} == {"shard-0", "shard-1"}
    # the typed query travels as its JSON: the same answer
    assert _hits(setup["client"].query(parse_query(doc))) == _hits(embedded)
    # the command line: mocap query --server ADDR LEARNED.json
    assert main(["query", "--server", setup["address"], str(setup["learned"]), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["hits"] == embedded.to_json()["hits"]


def test_the_service_refuses_learned_queries_as_the_embedded_database_does(
    setup: dict[str, Any], tmp_path: Path
) -> None:
    doc = json.loads(setup["learned"].read_text())
    db, client = setup["db"], setup["client"]
    other = json.loads(json.dumps(doc))
    other["template"]["digest"] = "0" * 64
    bad = json.loads(json.dumps(doc))
    bad["template"]["tau"] = 7
    for wrong, reason in ((other, "FEATURE_SET_MISMATCH"), (bad, "MALFORMED_REQUEST")):
        assert _reason(db.query, wrong) == reason
        assert _reason(client.query, wrong) == reason
    # SPEC fields beside a learned query, or a SPEC in learned_query: refused, naming them
    req = rpc.learned_to_proto(json.dumps(doc), qpb.SearchMotionsRequest)
    req.rank = True
    with pytest.raises(MocapError) as info:
        client._call("SearchMotions", req)
    assert info.value.reason == "MALFORMED_REQUEST" and "rank" in info.value.message
    spec = {"example": {"doc": setup["docs"]["13_29.amc"].doc}, "query": LOWER}
    req = rpc.learned_to_proto(json.dumps(spec), qpb.SearchMotionsRequest)
    with pytest.raises(MocapError) as info:
        client._call("SearchMotions", req)
    assert info.value.reason == "MALFORMED_REQUEST"
    assert info.value.metadata.get("field") == "learned_query"


def test_annotate_through_the_service_prints_and_stores_what_embedded_does(
    setup: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    learned, folder, address = str(setup["learned"]), str(setup["folder"]), setup["address"]
    assert main(["annotate", folder, "--queries", learned, "--json"]) == 0
    embedded = json.loads(capsys.readouterr().out)["annotations"]
    assert main(["annotate", "--server", address, "--queries", learned, "--json",
                 "--store"]) == 0  # fmt: skip
    served = json.loads(capsys.readouterr().out)["annotations"]
    assert embedded and served == embedded
    # stored in the shards: the embedded catalogue and ListMotions show the same labels
    with Database.open(folder) as db:
        stored = [r for r in db.labels() if r["query"] == "jack"]
    assert len(stored) == len(embedded)
    listed = [dict(lb, doc=d["doc"]) for d in setup["client"].documents() for lb in d["labels"]
              if lb["query"] == "jack"]  # fmt: skip
    assert sorted(listed, key=lambda r: (r["doc"], r["start_frame"])) == stored
    fps = {d.doc: d.fps for d in setup["db"].documents()}
    assert [(r["doc"], round(r["start_s"] * fps[r["doc"]])) for r in embedded] == [
        (r["doc"], r["start_frame"]) for r in stored
    ]
    # more matches than a query may return: refused, never labels silently lost
    q = parse_query(json.loads(setup["learned"].read_text()))
    for where in (setup["db"], setup["client"]):
        assert _reason(annotate, where, [q], limit=1) == "TOO_MANY_HITS"
    # ReplaceLabels refuses a stranger and a stretch outside the document
    client = setup["client"]
    assert _reason(client.replace_labels, "0123456789abcdef", "q", []) == "DOCUMENT_NOT_FOUND"
    jj = setup["docs"]["13_29.amc"]
    outside = [("x", 0, jj.frames + 1, 0.5)]
    assert _reason(client.replace_labels, jj.doc, "q", outside) == "MALFORMED_REQUEST"


def test_a_label_filter_splits_the_hits_alike_embedded_and_through_the_service(
    setup: dict[str, Any],
) -> None:
    jj = setup["docs"]["13_29.amc"]
    client = setup["client"]
    waves = [("wave", 0, 200, 0.5), ("wave", 600, 700, 1.0)]
    assert client.replace_labels(jj.doc, "manual", waves) == 2
    base = {"example": {"doc": jj.doc, "start_s": 1.3, "end_s": 2.4}, "query": LOWER,
            "collapse": 0, "limit": 1000}  # fmt: skip
    with Database.open(setup["folder"]) as db:  # a reader opened after the labels were stored
        answers = {}
        for name, labels in (("all", None), ("any", {"any": ["wave"]}),
                             ("none", {"none": ["wave", "no-such-label"]})):  # fmt: skip
            spec = base if labels is None else dict(base, labels=labels)
            answers[name] = _hits(db.query(spec))
            assert _hits(client.query(spec)) == answers[name], name
    every, inside, outside = (set(answers[k]) for k in ("all", "any", "none"))
    assert inside and outside, "each side holds hits: the split is a real one"
    assert inside | outside == every and not inside & outside

    def overlaps(h: tuple[Any, ...]) -> bool:
        return h[0] == jj.doc and any(h[2] < b and a < h[3] for a, b in ((0, 200), (600, 700)))

    assert all(overlaps(h) for h in inside) and not any(overlaps(h) for h in outside)


def test_mocap_list_prints_the_same_documents_and_labels_embedded_and_served(
    setup: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    folder, address = str(setup["folder"]), setup["address"]
    jj = setup["docs"]["13_29.amc"]
    marks = [("listed", 10, 130, 0.25), ("listed", 700, 820, 0.5)]
    assert setup["client"].replace_labels(jj.doc, "list-test", marks) == 2
    out = {}
    for where, args in (("embedded", [folder]), ("served", ["--server", address])):
        assert main(["list", *args, "--json"]) == 0
        out[where] = json.loads(capsys.readouterr().out)
        assert main(["list", *args, "--label", "listed", "--json"]) == 0
        out[where + " filtered"] = json.loads(capsys.readouterr().out)
    assert out["served"] == out["embedded"]
    assert out["served filtered"] == out["embedded filtered"]
    every = out["embedded"]["documents"]
    assert sorted(d["path"] for d in every) == sorted(d.path for d in setup["db"].documents())
    assert out["embedded"]["frames"] == sum(d.frames for d in setup["db"].documents())
    # the filter keeps exactly the document labelled "listed", with its stretches in seconds
    (only,) = out["embedded filtered"]["documents"]
    assert only["doc"] == jj.doc
    mine = [lb for lb in only["labels"] if lb["query"] == "list-test"]
    assert [(lb["start_frame"], lb["end_frame"], lb["cost"]) for lb in mine] == [
        (a, b, c) for _, a, b, c in marks
    ]
    assert mine[0]["start_s"] == pytest.approx(10 / jj.fps)
    # a database folder and --server together, or neither: refused with a reason
    assert main(["list", folder, "--server", address]) == 1
    assert "no database folder" in capsys.readouterr().err


@pytest.mark.parametrize("mode", ["spec", "both"])
def test_a_learned_spec_gives_the_same_hits_embedded_and_through_the_service(
    setup: dict[str, Any], mode: str
) -> None:
    """The learned SPEC (`learned_spec`) travels in the same ``learned_query`` text: the
    shards answer it with their inverted lists (mode spec) or verify its windows with the
    template (mode both), the same hits as embedded."""
    from dataclasses import replace

    from mocap_retrieval.indexer.learned_spec import learn_spec

    db = setup["db"]
    q = parse_query(json.loads(setup["learned"].read_text()), db.feature_set)
    jj, neg = setup["docs"]["13_29.amc"], setup["docs"]["16_01.amc"]
    bits = db.bits(jj.doc)
    pos = [Clip(bits[a:b], jj.fps, f"13_29:{a}:{b}") for a, b in JACKS]
    chosen = learn_spec(q, pos, db.feature_set,
                        negatives=[Clip(db.bits(neg.doc), neg.fps, "16_01")])  # fmt: skip
    spec = chosen["alone" if mode == "spec" else "preselect"]
    doc = replace(q, spec=spec, mode=mode).to_json()
    embedded = db.query(doc)
    served = setup["client"].query(doc)
    assert embedded.hits, "no hits: the comparison would prove nothing"
    assert _hits(served) == _hits(embedded)
    assert served.total_hits == embedded.total_hits


def test_annotate_through_a_service_of_a_lower_max_hits(
    sample_db: Path, serve: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A service configured with ``limits.max_hits`` under `ANNOTATE_SERVER_LIMIT` refuses
    that limit by name; ``mocap annotate --server`` then asks for the service's own bound and
    prints what embedded prints."""
    from .conftest import CMU

    learned = str(tmp_path / "jack.json")
    jacks = [f"{CMU / '13_29.amc'}:{a}:{b}" for a, b in JACKS]
    assert main(["learn", learned, "--positive", *jacks, "--negative", str(CMU / "16_01.amc")]) == 0
    folder = tmp_path / "low"
    shutil.copytree(sample_db, folder)
    (folder / "service.toml").write_text("[limits]\nmax_hits = 50\n")
    served = serve(folder, None, ["--in-process-shards"])
    capsys.readouterr()
    assert main(["annotate", str(folder), "--queries", learned, "--json"]) == 0
    embedded = json.loads(capsys.readouterr().out)["annotations"]
    status = main(["annotate", "--server", served.address, "--queries", learned, "--json"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert embedded and json.loads(captured.out)["annotations"] == embedded
