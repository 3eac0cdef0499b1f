"""The SPEC parser: each documented reason, and messages that never echo a huge input."""

from __future__ import annotations

from typing import Any

import pytest
from mocap_retrieval.indexer.errors import MocapError, SpecError
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.spec import (
    LIMITS,
    DocExample,
    Limits,
    Merge,
    parse_doc_id,
    parse_spec,
)

FS = load_feature_set(None)
LEAF = {"index": "lower", "features": ["F5", "F6"]}
DOC = "0123456789abcdef"
EX = {"doc": DOC}


def _reason(spec: Any, limits: Limits = LIMITS) -> tuple[str, str]:
    with pytest.raises(SpecError) as info:
        parse_spec(spec, FS, limits=limits)
    err = info.value
    assert isinstance(err, ValueError) and isinstance(err, MocapError)
    return err.reason, str(err)


def _nested(depth: int) -> dict[str, Any]:
    """A query expression of `depth` (a leaf has depth 1)."""
    node: dict[str, Any] = LEAF
    for _ in range(depth - 1):
        node = {"merge": [node, LEAF], "theta": 0.5}
    return node


@pytest.mark.parametrize(
    ("spec", "reason", "message"),
    [
        ({"example": EX, "query": {"index": "lower", "features": ["F7"]}}, "UNKNOWN_FEATURE",
         "not in index 'lower'"),
        ({"example": EX, "query": {"index": "middle", "features": ["F5"]}}, "UNKNOWN_FEATURE",
         "unknown index 'middle'"),
        ({"example": EX, "query": {"index": "lower", "features": ["F5"],
                                   "mask_cells": [["F7", 1]]}}, "UNKNOWN_FEATURE", "F7"),
        ({"example": EX, "query": {"index": "lower", "features": []}}, "NO_FEATURE_SELECTED",
         "selects no feature"),
        ({"example": EX, "query": _nested(17)}, "QUERY_TOO_DEEP", "deeper than 16"),
        ({"example": EX, "query": LEAF, "limit": 100_001}, "TOO_MANY_HITS", "100000"),
        ({"example": EX, "query": {"merge": [LEAF, LEAF]}}, "MALFORMED_REQUEST", "theta"),
        ({"example": {"doc": 7}, "query": LEAF}, "MALFORMED_REQUEST", "strings since"),
        ({"example": {"doc": "XYZ"}, "query": LEAF}, "MALFORMED_REQUEST", "16 lowercase hex"),
        ({"example": {"doc": DOC.upper()}, "query": LEAF}, "MALFORMED_REQUEST", "lowercase"),
        ({"example": {"doc": True}, "query": LEAF}, "MALFORMED_REQUEST", "16 lowercase hex"),
        ({"example": EX, "query": LEAF, "max_cost": 1}, "MALFORMED_REQUEST", '"rank": true'),
        ({"example": EX, "query": LEAF, "limit": 0}, "MALFORMED_REQUEST", "limit"),
        ("[1, 2]", "MALFORMED_REQUEST", "JSON object"),
    ],
)  # fmt: skip
def test_each_reason(spec: Any, reason: str, message: str) -> None:
    got, text = _reason(spec)
    assert got == reason, text
    assert message in text


def test_depth_16_is_allowed_and_the_bound_is_configurable() -> None:
    qs = parse_spec({"example": EX, "query": _nested(16)}, FS)
    assert isinstance(qs.query, Merge) and len(qs.leaves()) == 16
    assert LIMITS.max_depth == 16
    assert _reason({"example": EX, "query": _nested(3)}, Limits(max_depth=2))[0] == (
        "QUERY_TOO_DEEP"
    )
    assert parse_spec({"example": EX, "query": LEAF, "limit": 100_000}, FS).limit == 100_000


def test_doc_ids_are_strings() -> None:
    qs = parse_spec({"example": {"doc": DOC, "start_s": 1.0}, "query": LEAF}, FS)
    assert qs.example == DocExample(DOC, 1.0, None)
    assert parse_doc_id(DOC) == DOC
    with pytest.raises(SpecError, match="mocap migrate") as info:
        parse_doc_id(12)
    assert info.value.reason == "MALFORMED_REQUEST" and info.value.metadata["field"] == "doc"


HUGE = "x" * 100_000


@pytest.mark.parametrize(
    "spec",
    [
        {"example": EX, "query": LEAF | {HUGE: 1}},
        {"example": EX, HUGE: 1, "query": LEAF},
        {"example": EX, "query": {"index": HUGE, "features": ["F5"]}},
        {"example": EX, "query": {"index": HUGE, "features": []}},
        {"example": EX, "query": {"index": "lower", "features": [HUGE]}},
        {"example": EX, "query": {"index": "lower", "features": ["F5", HUGE, HUGE]}},
        {"example": EX, "query": {"index": "lower", "features": ["F5"],
                                  "mask_cells": [[HUGE, 1]]}},
        {"example": EX, "query": LEAF, "limit": 10**5000},
        {"example": EX, "query": LEAF, "limit": HUGE},
        {"example": EX, "query": LEAF, "collapse": HUGE},
        {"example": EX, "query": LEAF, "rank": True, "max_cost": 10**5000},
        {"example": EX, "query": {"merge": [LEAF, LEAF], "theta": 10**5000}},
        {"example": {"doc": 10**5000}, "query": LEAF},
        {"example": {"doc": HUGE}, "query": LEAF},
        {"example": {"doc": DOC, "start_s": 10**5000}, "query": LEAF},
        {"example": EX, "query": LEAF | {"mask_columns": [10**5000]}},
        "{" + HUGE,
    ],
)  # fmt: skip
def test_messages_never_echo_a_huge_input(spec: Any) -> None:
    reason, text = _reason(spec)
    assert len(text) < 600, text[:200]
    assert reason in {"MALFORMED_REQUEST", "UNKNOWN_FEATURE", "NO_FEATURE_SELECTED",
                      "TOO_MANY_HITS"}  # fmt: skip
    with pytest.raises(SpecError) as info:
        parse_spec(spec, FS)
    meta = info.value.to_json()["error"]["metadata"]
    assert all(len(str(v)) < 200 for v in meta.values()), meta


@pytest.mark.parametrize(
    ("labels", "field"),
    [
        (["kick"], "labels"),  # a list, not the object
        ({}, "labels"),
        ({"all": ["kick"]}, "labels"),
        ({"any": []}, "labels.any"),
        ({"any": "kick"}, "labels.any"),
        ({"none": ["kick", ""]}, "labels.none"),
        ({"any": ["kick"], "none": ["kick"]}, "labels.none"),
        ({"none": ["x"] * (LIMITS.max_label_names + 1)}, "labels.none"),
    ],
)
def test_a_malformed_label_filter_is_refused_naming_its_key(labels: Any, field: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec({"example": EX, "query": LEAF, "labels": labels}, FS)
    assert info.value.reason == "MALFORMED_REQUEST" and info.value.metadata["field"] == field


def test_a_label_filter_parses_into_names_without_repeats() -> None:
    qs = parse_spec({"example": EX, "query": LEAF,
                     "labels": {"any": ["kick", "kick", "punch"], "none": ["squat"]}})  # fmt: skip
    assert qs.labels is not None
    assert (qs.labels.any_of, qs.labels.none_of) == (("kick", "punch"), ("squat",))
    assert parse_spec({"example": EX, "query": LEAF}).labels is None
