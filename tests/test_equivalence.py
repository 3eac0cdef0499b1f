"""One system: every SPEC gives the same hits, ids, costs and error reasons in five places.

The places: the embedded database (1 shard), the query service over a 1-shard database, the
query service over a 3-shard database built from the same files (with shard processes, and
with the shards in the service's process: ``--in-process-shards``), and the viewer's backend
(its own files, indexed into a temporary database). The services are real ``mocap serve``
processes with real shard processes. Valid SPECs cover leaves, merge, intersect, ranking
(by each cost measure),
``max_cost``, ``collapse``, ``labels`` and every example kind (path, path with its skeleton,
document, sketch, poses, feature bits); the invalid ones cover one SPEC error of each
documented reason.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mocap_retrieval.indexer import (
    BitsExample,
    Database,
    MocapError,
    PosesExample,
    example_bits,
)
from mocap_retrieval.plugins import SAMPLE_DATA, read_motion

from tests.service.conftest import Served, mocap

CMU = SAMPLE_DATA / "cmu"
FILES = sorted(p.resolve() for p in CMU.glob("*.amc"))
EX = str((CMU / "13_29.amc").resolve())
SKETCHES = Path(SAMPLE_DATA).parent / "sketches"

LOWER = {"index": "lower", "features": ["F3", "F4"], "mask_shorter_than_s": 0.2}
UPPER = {"index": "upper", "features": ["F15", "F16"], "mask_shorter_than_s": 0.2}
JJ = {"path": EX, "start_s": 1.3, "end_s": 2.4}


def _deep(depth: int) -> dict[str, Any]:
    node: dict[str, Any] = dict(LOWER)
    for _ in range(depth - 1):
        node = {"merge": [node, dict(LOWER)], "theta": 0.5}
    return node


def _valid_specs(doc: str, poses: PosesExample, bits: BitsExample) -> dict[str, dict[str, Any]]:
    return {
        "leaf": {"example": JJ, "query": LOWER},
        "leaf_ranked": {"example": JJ, "query": UPPER, "rank": True, "limit": 7},
        "merge_ranked": {
            "example": JJ,
            "query": {"merge": [LOWER, UPPER], "theta": 0.5},
            "rank": True,
        },
        "intersect": {"example": JJ, "query": {"intersect": [LOWER, UPPER]}},
        "max_cost": {"example": JJ, "query": LOWER, "rank": True, "max_cost": 1.5},
        "collapse_off": {"example": JJ, "query": LOWER, "collapse": 0, "limit": 30},
        "per_leaf_examples": {
            "query": {
                "merge": [
                    dict(LOWER, example=JJ),
                    dict(UPPER, example={"path": EX, "start_s": 1.0, "end_s": 2.6}),
                ],
                "theta": 0.4,
            },
            "rank": True,
        },
        "skeleton": {
            "example": dict(JJ, skeleton=str((CMU / "13.asf").resolve())),
            "query": LOWER,
            "rank": True,
        },
        "doc": {
            "example": {"doc": doc, "start_s": 1.3, "end_s": 2.4},
            "query": LOWER,
            "rank": True,
        },
        "sketch": {
            "example": {"sketch": str(SKETCHES / "jumping_jack.toml")},
            "query": {"index": "lower", "features": ["F5", "F6"]},
            "rank": True,
        },
        "poses": {"example": poses, "query": UPPER, "rank": True},
        "bits": {
            "example": bits,
            "query": {"merge": [LOWER, UPPER], "theta": 0.5},
            "rank": True,
        },
        # the ranking's other cost measures (indexer.ranking_costs); the quantities travel
        # with the example's bits (path: evaluated by the service; poses: cached there by
        # the "poses" SPEC above, with them)
        "ranked_weighted": {"example": JJ, "query": UPPER, "rank": "weighted", "limit": 9},
        "ranked_quantities": {
            "example": JJ,
            "query": {"merge": [LOWER, UPPER], "theta": 0.5},
            "rank": "quantities",
        },
        "poses_quantities": {"example": poses, "query": UPPER, "rank": "quantities"},
        # a stored document's quantities come from its shard's poses (GetExampleFeatures
        # with quantities), after the "doc" SPEC above cached that example without them
        "doc_quantities": {
            "example": {"doc": doc, "start_s": 1.3, "end_s": 2.4},
            "query": LOWER,
            "rank": "quantities",
        },
        # nothing is labelled here: carried everywhere, a "none" filter keeps every hit
        "labels_none": {"example": JJ, "query": LOWER, "labels": {"none": ["kick"]}},
    }


def _invalid_specs(bits_elsewhere: BitsExample) -> dict[str, tuple[dict[str, Any], str]]:
    return {
        "unknown_feature": ({"example": JJ, "query": {"index": "lower", "features": ["F99"]}},
                            "UNKNOWN_FEATURE"),
        "unknown_index": ({"example": JJ, "query": {"index": "arms", "features": ["F3"]}},
                          "UNKNOWN_FEATURE"),
        "no_feature": ({"example": JJ, "query": {"index": "lower", "features": []}},
                       "NO_FEATURE_SELECTED"),
        "too_deep": ({"example": JJ, "query": _deep(17)}, "QUERY_TOO_DEEP"),
        "merge_without_theta": ({"example": JJ, "query": {"merge": [LOWER, UPPER]}},
                                "MALFORMED_REQUEST"),
        "missing_doc": ({"example": {"doc": "0123456789abcdef"}, "query": LOWER},
                        "DOCUMENT_NOT_FOUND"),
        "integer_doc": ({"example": {"doc": 3}, "query": LOWER}, "MALFORMED_REQUEST"),
        "empty_range": ({"example": {"path": EX, "start_s": 500.0, "end_s": 501.0},
                         "query": LOWER}, "EMPTY_EXAMPLE"),
        "too_many_hits": ({"example": JJ, "query": LOWER, "limit": 10_000_000},
                          "TOO_MANY_HITS"),
        "max_cost_unranked": ({"example": JJ, "query": LOWER, "max_cost": 1.0},
                              "MALFORMED_REQUEST"),
        "feature_set_mismatch": ({"example": bits_elsewhere, "query": LOWER},
                                 "FEATURE_SET_MISMATCH"),
        "rank_unknown_cost": ({"example": JJ, "query": LOWER, "rank": "cosine"},
                              "MALFORMED_REQUEST"),
        "labels_any_empty": ({"example": JJ, "query": LOWER, "labels": {"any": []}},
                             "MALFORMED_REQUEST"),
    }  # fmt: skip


Answer = dict[str, Any]


def _answer(run: Callable[[dict[str, Any]], dict[str, Any]], spec: dict[str, Any]) -> Answer:
    """``{"hits": [(doc, path, start, end, cost)], "total": n}`` or ``{"reason": R}``."""
    try:
        out = run(spec)
    except Exception as exc:
        reason = getattr(exc, "reason", None)
        if not reason:
            raise
        return {"reason": reason}
    hits = [(h["doc"], h["path"], h["start_frame"], h["end_frame"],
             None if h["cost"] is None else round(h["cost"], 9)) for h in out["hits"]]  # fmt: skip
    return {"hits": hits, "total": out["total_hits"]}


@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    from mocap_retrieval.query_service.client import Client
    from mocap_retrieval.viewer._backend import FileBackend

    tmp = tmp_path_factory.mktemp("equivalence")
    mocap("index", str(tmp / "db1"), *map(str, FILES), "--json")
    mocap("index", str(tmp / "db3"), *map(str, FILES), "--shards", "3", "--json")
    shutil.copytree(tmp / "db3", tmp / "db3-in-process")  # a folder has one server
    served = [Served(tmp / "db1", None), Served(tmp / "db3", 3),
              Served(tmp / "db3-in-process", 3, ["--in-process-shards"])]  # fmt: skip
    clients = [Client(s.address, timeout_s=60.0) for s in served]
    db = Database.open(tmp / "db1")
    viewer = FileBackend([str(f) for f in FILES])

    def service(client: Any) -> Callable[[dict[str, Any]], dict[str, Any]]:
        def run(spec: dict[str, Any]) -> dict[str, Any]:
            result = client.query(spec)
            return result if isinstance(result, dict) else result.to_json()

        return run

    try:
        yield {
            "db": db,
            "runs": {
                "embedded": lambda spec: db.query(spec).to_json(),
                "service_1_shard": service(clients[0]),
                "service_3_shards": service(clients[1]),
                "service_3_in_process_shards": service(clients[2]),
                "viewer": viewer.run_query,
            },
            "tmp": tmp,
        }
    finally:
        db.close()
        for c in clients:
            c.close()
        for s in served:
            s.stop()
        shutil.rmtree(tmp, ignore_errors=True)


def _examples(db: Database) -> tuple[str, PosesExample, BitsExample, BitsExample]:
    doc = next(d.doc for d in db.documents() if d.path == EX)
    motion = read_motion(EX)
    poses = PosesExample(motion.positions[156:288], tuple(motion.joint_names), motion.fps,
                         motion.hl)  # fmt: skip
    bits = example_bits(PosesExample(motion.positions, tuple(motion.joint_names), motion.fps,
                                     motion.hl, 1.3, 2.4), db.feature_set)  # fmt: skip
    elsewhere = BitsExample(bits.bits, bits.fps, bits.feature_ids, "0" * 64)
    return doc, poses, bits, elsewhere


def test_every_valid_spec_agrees_in_five_places(places: dict[str, Any]) -> None:
    doc, poses, bits, _ = _examples(places["db"])
    specs = _valid_specs(doc, poses, bits)
    disagreements = []
    for name, spec in specs.items():
        answers = {where: _answer(run, spec) for where, run in places["runs"].items()}
        ref = answers["embedded"]
        assert "hits" in ref, f"{name}: the embedded database refused it: {ref}"
        assert ref["hits"], f"{name}: no hits, so the comparison would prove nothing"
        for where, a in answers.items():
            if a != ref:
                disagreements.append((name, where, a, ref))
    assert not disagreements, disagreements[:3]


def test_costs_are_ordered_and_ids_are_content_digests(places: dict[str, Any]) -> None:
    doc, poses, bits, _ = _examples(places["db"])
    out = places["db"].query(_valid_specs(doc, poses, bits)["merge_ranked"]).to_json()
    costs = [h["cost"] for h in out["hits"]]
    assert costs == sorted(costs) and all(math.isfinite(c) for c in costs)
    assert all(len(h["doc"]) == 16 and int(h["doc"], 16) >= 0 for h in out["hits"])


def test_every_invalid_spec_gives_the_same_reason_in_five_places(places: dict[str, Any]) -> None:
    *_, elsewhere = _examples(places["db"])
    wrong = []
    for name, (spec, reason) in _invalid_specs(elsewhere).items():
        for where, run in places["runs"].items():
            got = _answer(run, spec)
            if got != {"reason": reason}:
                wrong.append((name, where, got, reason))
    assert not wrong, wrong


def test_an_embedded_error_is_a_mocap_error_with_metadata(places: dict[str, Any]) -> None:
    with pytest.raises(MocapError) as info:
        places["db"].query({"example": {"doc": "0123456789abcdef"}, "query": LOWER})
    assert info.value.reason == "DOCUMENT_NOT_FOUND"
    assert info.value.metadata["doc"] == "0123456789abcdef"
