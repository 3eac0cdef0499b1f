"""Conversions between the engine's types and mocap.v1 messages: mechanical, no rules.

Contract
--------
These functions translate and never decide: every rule about a SPEC lives in
`mocap_retrieval.indexer.spec.parse_spec`, every rule about hits in `indexer.engine`.

- `spec_from_proto` gives the SPEC mapping of a ``SearchMotionsRequest`` or
  ``SearchShardRequest`` with exactly the keys the request sets (no defaults: a merge without
  ``theta`` stays without it, so `parse_spec` refuses it; an unset ``collapse`` stays absent);
  a ``poses``/``features`` example becomes a `PosesExample`/`BitsExample` object.
- `spec_to_proto` is its inverse, for a SPEC mapping (JSON values, or example objects); a
  value a message cannot carry is a `SpecError` naming its key. `query_spec_to_proto` sends a
  parsed `QuerySpec` (the front door to its shards). A learned query travels as its JSON
  text in ``learned_query`` (`learned_to_proto`); `spec_from_proto` leaves that field to
  the caller (`learned_from_proto`), which refuses it beside SPEC fields.
- `label_to_proto`/`label_from_proto`: a stored label (`indexer.labels`) <-> ``Label``.
- `result_to_proto`/`result_from_proto`: `QueryResult` <-> ``SearchShardResponse`` /
  ``SearchMotionsResponse``; `document_to_proto`/`document_from_proto`: `Document` <->
  ``Document`` message (hits and documents carry the 16-hex document id).

Arrays travel as raw little-endian bytes: feature bits packed with ``numpy.packbits``
row-major over ``(n_frames, n_features)``, poses as float32 ``(n_frames, n_joints, 3)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import numpy as np
from google.protobuf.message import Message
from mocap.common.v1 import common_pb2 as pb
from mocap.query.v1 import query_pb2 as qpb

from ..engine import Hit, QueryResult
from ..errors import SpecError
from ..shard import Document
from ..spec import (
    EXAMPLE_KEYS,
    LABEL_KEYS,
    LEAF_KEYS,
    LIMITS,
    RANK_COSTS,
    SPEC_KEYS,
    BitsExample,
    DocExample,
    Intersect,
    Leaf,
    Merge,
    Node,
    PathExample,
    PosesExample,
    QuerySpec,
    SketchExample,
    check_keys,
    parse_doc_id,
    rank_cost,
)

__all__ = [
    "add_hits",
    "bits_example",
    "bits_from_proto",
    "bits_to_proto",
    "document_from_proto",
    "document_to_proto",
    "example_from_proto",
    "example_to_proto",
    "hit_from_proto",
    "hit_to_proto",
    "label_from_proto",
    "label_to_proto",
    "learned_from_proto",
    "learned_to_proto",
    "matrix_from_proto",
    "matrix_message",
    "matrix_text",
    "matrix_to_proto",
    "poses_from_proto",
    "poses_to_proto",
    "quantities_from_proto",
    "query_spec_to_proto",
    "result_from_proto",
    "result_to_proto",
    "skeleton_from_proto",
    "spec_from_proto",
    "spec_to_proto",
]

_Req = TypeVar("_Req", bound=Message)


# --------------------------------------------------------------------------------------
# Arrays
# --------------------------------------------------------------------------------------
def bits_to_proto(
    bits: np.ndarray, fps: float, feature_ids: tuple[str, ...] | list[str], version: str
) -> pb.FeatureBits:
    """Pack per-frame feature values.

    Parameters
    ----------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
    fps : float
        Frames per second.
    feature_ids : sequence of str
        Column ids of `bits`.
    version : str
        The feature set's digest.
    """
    bits = np.asarray(bits, dtype=bool)
    if bits.ndim != 2 or bits.shape[1] != len(feature_ids):
        raise ValueError(f"bits must be (n_frames, {len(feature_ids)}), got {bits.shape}")
    return pb.FeatureBits(
        fps=float(fps),
        feature_ids=list(feature_ids),
        n_frames=bits.shape[0],
        packed=np.packbits(bits, axis=None).tobytes(),
        feature_set_version=version,
    )


def bits_from_proto(msg: pb.FeatureBits) -> np.ndarray:
    """Unpack `bits_to_proto`: shape=(n_frames, n_features), bool."""
    n, f = int(msg.n_frames), len(msg.feature_ids)
    if n < 0 or len(msg.packed) != (n * f + 7) // 8:
        raise ValueError(
            f"example.features: {len(msg.packed)} packed bytes do not hold {n} x {f} bits"
        )
    flat = np.unpackbits(np.frombuffer(msg.packed, dtype=np.uint8), count=n * f)
    return flat.reshape(n, f).astype(bool)


def poses_to_proto(
    positions: np.ndarray,
    fps: float,
    joint_names: tuple[str, ...] | list[str],
    hl: float,
    start_frame: int = 0,
    skeleton: Any = None,
) -> pb.Poses:
    """Poses message; `positions` shape=(n_frames, n_joints, 3), float32, metres.

    `skeleton` (a `SourceSkeleton` in joint convention over the same frames, or None) fills
    the bone fields.
    """
    pos = np.ascontiguousarray(positions, dtype="<f4")
    if pos.ndim != 3 or pos.shape[1:] != (len(joint_names), 3):
        raise ValueError(f"positions must be (n, {len(joint_names)}, 3), got {pos.shape}")
    msg = pb.Poses(
        fps=float(fps),
        joint_names=list(joint_names),
        n_frames=pos.shape[0],
        positions=pos.tobytes(),
        hl=float(hl),
        start_frame=start_frame,
    )
    if skeleton is not None:
        msg.bone_names.extend(skeleton.names)
        msg.bone_parents.extend(int(p) for p in skeleton.parents)
        msg.bone_offsets = np.ascontiguousarray(skeleton.offsets, "<f4").tobytes()
        msg.local_rotations = np.ascontiguousarray(skeleton.local_rotations, "<f4").tobytes()
        msg.root_translations = np.ascontiguousarray(skeleton.root_translations, "<f4").tobytes()
    return msg


def skeleton_from_proto(msgs: list[pb.Poses]) -> Any:
    """The `SourceSkeleton` (joint convention) of a stream of Poses; None when it has none."""
    from mocap_retrieval.plugins import SourceSkeleton

    if not msgs or not msgs[0].bone_names:
        return None
    b = len(msgs[0].bone_names)
    rots, trans = [], []
    for m in msgs:
        n = int(m.n_frames)
        if len(m.local_rotations) != n * b * 16 or len(m.root_translations) != n * 12:
            raise ValueError(f"poses: bone data do not hold {n} frames x {b} bones")
        rots.append(np.frombuffer(m.local_rotations, "<f4").reshape(n, b, 4))
        trans.append(np.frombuffer(m.root_translations, "<f4").reshape(n, 3))
    if len(msgs[0].bone_offsets) != b * 12:
        raise ValueError(f"poses: bone_offsets do not hold {b} x 3 float32")
    return SourceSkeleton(
        names=tuple(msgs[0].bone_names),
        parents=np.array(msgs[0].bone_parents, np.int32),
        offsets=np.frombuffer(msgs[0].bone_offsets, "<f4").reshape(b, 3),
        local_rotations=np.concatenate(rots).astype(np.float32),
        root_translations=np.concatenate(trans).astype(np.float32),
    )


def poses_from_proto(msg: pb.Poses) -> np.ndarray:
    """Positions of a Poses message: shape=(n_frames, n_joints, 3), float32, metres."""
    n, j = int(msg.n_frames), len(msg.joint_names)
    if n < 0 or len(msg.positions) != n * j * 12:
        raise ValueError(f"poses: {len(msg.positions)} bytes do not hold {n} x {j} x 3 float32")
    return np.frombuffer(msg.positions, dtype="<f4").reshape(n, j, 3).astype(np.float32)


def bits_example(example: BitsExample) -> pb.FeatureBits:
    """The FeatureBits message of a `BitsExample` (its range, if any, travels separately),
    with its quantities when it has them."""
    msg = bits_to_proto(example.bits, example.fps, example.feature_ids, example.digest)
    if example.quantities is not None:
        q = np.ascontiguousarray(example.quantities, dtype="<f4")
        if q.shape != example.bits.shape:
            raise ValueError(f"quantities must be {example.bits.shape}, got {q.shape}")
        msg.quantities = q.tobytes()
    return msg


def quantities_from_proto(msg: pb.FeatureBits) -> np.ndarray | None:
    """The float32 ``(n_frames, n_features)`` quantities of a FeatureBits (None: not sent)."""
    if not msg.quantities:
        return None
    n, f = int(msg.n_frames), len(msg.feature_ids)
    if len(msg.quantities) != 4 * n * f:
        raise SpecError(f"example.features: {len(msg.quantities)} quantity bytes do not hold "
                        f"{n} x {f} float32", field="example.features.quantities")  # fmt: skip
    return np.frombuffer(msg.quantities, dtype="<f4").reshape(n, f).astype(np.float32)


# --------------------------------------------------------------------------------------
# Examples
# --------------------------------------------------------------------------------------
def example_from_proto(msg: pb.Example) -> Any:
    """The SPEC form of an Example: a JSON-like dict, or a `PosesExample`/`BitsExample`.

    A message without a source becomes ``{}`` (`parse_spec` names what is missing).
    """
    start = msg.start_s if msg.HasField("start_s") else None
    end = msg.end_s if msg.HasField("end_s") else None
    src = msg.WhichOneof("source")
    if src == "features":
        f = msg.features
        return BitsExample(bits_from_proto(f), float(f.fps), tuple(f.feature_ids),
                           f.feature_set_version, start, end, quantities_from_proto(f))  # fmt: skip
    if src == "poses":
        p = msg.poses
        return PosesExample(poses_from_proto(p), tuple(p.joint_names), float(p.fps),
                            float(p.hl), start, end)  # fmt: skip
    out: dict[str, Any] = {} if src is None else {src: getattr(msg, src)}
    if start is not None:
        out["start_s"] = start
    if end is not None:
        out["end_s"] = end
    if msg.skeleton:
        out["skeleton"] = msg.skeleton
    return out


def example_to_proto(example: Any, where: str = "example") -> pb.Example:
    """An example of a SPEC (JSON object or example object) as its message."""
    msg = pb.Example()
    if isinstance(example, BitsExample):
        msg.features.CopyFrom(bits_example(example))
    elif isinstance(example, PosesExample):
        msg.poses.CopyFrom(poses_to_proto(example.positions, example.fps, example.joint_names,
                                          example.hl))  # fmt: skip
    elif isinstance(example, PathExample | DocExample | SketchExample):
        return example_to_proto(_example_json(example), where)
    elif isinstance(example, Mapping):
        check_keys(example, EXAMPLE_KEYS, where)
        if "doc" in example and not isinstance(example["doc"], str):
            parse_doc_id(example["doc"], f"{where}.doc")  # raises the SPEC's own message
        for key in ("path", "doc", "sketch", "skeleton"):
            if key in example:
                setattr(msg, key, _str(example[key], f"{where}.{key}"))
        for key in ("start_s", "end_s"):
            if key in example:
                setattr(msg, key, _num(example[key], f"{where}.{key}"))
        return msg
    else:
        raise SpecError(f'{where} must be an object like {{"path": ..., "start_s": ...}}',
                        field=where)  # fmt: skip
    if example.start_s is not None:
        msg.start_s = example.start_s
    if example.end_s is not None:
        msg.end_s = example.end_s
    return msg


def _example_json(ex: PathExample | DocExample | SketchExample) -> dict[str, Any]:
    if isinstance(ex, PathExample):
        out: dict[str, Any] = {"path": ex.path}
        if ex.skeleton is not None:
            out["skeleton"] = ex.skeleton
    elif isinstance(ex, DocExample):
        out = {"doc": ex.doc}
    else:
        out = {"sketch": ex.sketch}
    if ex.start_s is not None:
        out["start_s"] = ex.start_s
    if ex.end_s is not None:
        out["end_s"] = ex.end_s
    return out


# --------------------------------------------------------------------------------------
# SPECs
# --------------------------------------------------------------------------------------
def node_from_proto(node: pb.QueryNode) -> dict[str, Any]:
    """The SPEC form of a QueryNode: exactly the fields it sets (an empty node is ``{}``)."""
    kind = node.WhichOneof("node")
    if kind == "merge":
        m = node.merge
        out: dict[str, Any] = {"merge": [node_from_proto(m.a), node_from_proto(m.b)]}
        if m.theta != 0.0:
            out["theta"] = m.theta
        return out
    if kind == "intersect":
        return {"intersect": [node_from_proto(o) for o in node.intersect.operands]}
    if kind != "leaf":
        return {}
    leaf = node.leaf
    out = {"index": leaf.index, "features": list(leaf.features)}
    if leaf.mask_columns:
        out["mask_columns"] = list(leaf.mask_columns)
    if leaf.mask_cells:
        out["mask_cells"] = [[c.feature, c.column] for c in leaf.mask_cells]
    if leaf.HasField("mask_shorter_than_s"):
        out["mask_shorter_than_s"] = leaf.mask_shorter_than_s
    if leaf.HasField("max_mask_s"):
        out["max_mask_s"] = leaf.max_mask_s
    if leaf.trim_rest:
        out["trim_rest"] = True
    if leaf.HasField("example"):
        out["example"] = example_from_proto(leaf.example)
    return out


def spec_from_proto(req: Any) -> dict[str, Any]:
    """The SPEC mapping of a ``SearchMotionsRequest``/``SearchShardRequest`` (module doc)."""
    out: dict[str, Any] = {}
    if req.HasField("query"):
        out["query"] = node_from_proto(req.query)
    if req.HasField("example"):
        out["example"] = example_from_proto(req.example)
    if req.rank:
        out["rank"] = req.rank_cost or True
    elif req.rank_cost:
        raise SpecError(f"rank_cost {req.rank_cost!r} names the cost of a ranked query: set "
                        "rank = true", field="rank_cost")  # fmt: skip
    if req.limit != 0:
        out["limit"] = int(req.limit)
    if req.HasField("collapse"):
        out["collapse"] = req.collapse
    if req.HasField("max_cost"):
        out["max_cost"] = req.max_cost
    if req.HasField("labels"):
        lf = req.labels
        out["labels"] = {k: list(v) for k, v in (("any", lf.any), ("none", lf.none)) if v}
    return out


def learned_from_proto(req: Any) -> str | None:
    """The learned query's JSON text of a search request, or None when it carries a SPEC.

    Raises
    ------
    SpecError
        When the request sets SPEC fields beside ``learned_query`` (which would be ignored).
    """
    if not req.learned_query:
        return None
    given = sorted(spec_from_proto(req))
    if given:
        raise SpecError(f"a request with learned_query takes no SPEC fields, got {given}: put "
                        "limit, collapse and preselect in the learned document",
                        field=given[0])  # fmt: skip
    return str(req.learned_query)


def learned_to_proto(text: str, message: type[_Req] | None = None) -> _Req:
    """A learned query's JSON text as a ``SearchMotionsRequest`` (or `message`)."""
    req: Any = (message or qpb.SearchMotionsRequest)()
    req.learned_query = text
    return req  # type: ignore[no-any-return]


def node_to_proto(node: Any, where: str = "query") -> pb.QueryNode:
    """A SPEC ``query`` node (leaf, ``merge`` or ``intersect``) as a QueryNode."""
    if not isinstance(node, Mapping):
        raise SpecError(f"{where} must be an object (a leaf, merge or intersect)", field=where)
    msg = pb.QueryNode()
    if "merge" in node:
        check_keys(node, ("merge", "theta"), where)
        parts = _list(node["merge"], f"{where}.merge")
        msg.merge.SetInParent()
        for i, (part, field) in enumerate(zip(parts, ("a", "b"), strict=False)):
            getattr(msg.merge, field).CopyFrom(node_to_proto(part, f"{where}.merge[{i}]"))
        if len(parts) > 2:
            raise SpecError(f"{where}.merge must list exactly two queries [A, B]",
                            field=f"{where}.merge")  # fmt: skip
        if "theta" in node:
            msg.merge.theta = _num(node["theta"], f"{where}.theta")
        return msg
    if "intersect" in node:
        check_keys(node, ("intersect",), where)
        msg.intersect.SetInParent()
        parts = _list(node["intersect"], f"{where}.intersect")
        msg.intersect.operands.extend(
            node_to_proto(p, f"{where}.intersect[{i}]") for i, p in enumerate(parts)
        )
        return msg
    check_keys(node, LEAF_KEYS, where)
    leaf = msg.leaf
    leaf.SetInParent()
    if "index" in node:
        leaf.index = _str(node["index"], f"{where}.index")
    if "features" in node:
        leaf.features.extend(_str(f, f"{where}.features") for f in
                             _list(node["features"], f"{where}.features"))  # fmt: skip
    if "mask_columns" in node:
        leaf.mask_columns.extend(_int(c, f"{where}.mask_columns") for c in
                                 _list(node["mask_columns"], f"{where}.mask_columns"))  # fmt: skip
    for i, cell in enumerate(_list(node.get("mask_cells", []), f"{where}.mask_cells")):
        at = f"{where}.mask_cells[{i}]"
        if not isinstance(cell, list | tuple) or len(cell) != 2:
            raise SpecError(f"{at} must be [feature, column]", field=at)
        leaf.mask_cells.add(feature=_str(cell[0], at), column=_int(cell[1], at))
    for key in ("mask_shorter_than_s", "max_mask_s"):
        if node.get(key) is not None:
            setattr(leaf, key, _num(node[key], f"{where}.{key}"))
    if "trim_rest" in node:
        if not isinstance(node["trim_rest"], bool):
            raise SpecError(f"{where}.trim_rest must be true or false", field=f"{where}.trim_rest")
        leaf.trim_rest = node["trim_rest"]
    if "example" in node:
        leaf.example.CopyFrom(example_to_proto(node["example"], f"{where}.example"))
    return msg


def spec_to_proto(spec: Mapping[str, Any], message: type[_Req] | None = None) -> _Req:
    """A SPEC mapping as a ``SearchMotionsRequest`` (or `message`, e.g. SearchShardRequest).

    Raises
    ------
    SpecError
        For a key or value the message cannot carry (an unknown key, a string where a number
        goes); everything else is left to the server's `parse_spec`.
    """
    if not isinstance(spec, Mapping):
        raise SpecError("the SPEC must be a JSON object with a 'query' key")
    check_keys(spec, SPEC_KEYS, "spec")
    req: Any = (message or qpb.SearchMotionsRequest)()
    if "query" in spec:
        req.query.CopyFrom(node_to_proto(spec["query"]))
    if "example" in spec:
        req.example.CopyFrom(example_to_proto(spec["example"]))
    if "rank" in spec:
        req.rank, cost = rank_cost(spec["rank"])
        if isinstance(spec["rank"], str):
            req.rank_cost = cost
    if "limit" in spec:
        req.limit = _int(spec["limit"], "limit")
        if req.limit == 0:  # proto3 cannot tell 0 from unset (the default, 100 hits)
            raise SpecError(f"limit must be between 1 and {LIMITS.max_hits}, got 0",
                            field="limit")  # fmt: skip
    if "collapse" in spec and spec["collapse"] is not None:
        c = spec["collapse"]
        if c is True:
            raise SpecError("collapse must be a number in (0, 1] (the overlap that makes two "
                            "hits one), or 0 / false to keep every hit; got True",
                            field="collapse")  # fmt: skip
        req.collapse = 0.0 if c is False else _num(c, "collapse")
    if "max_cost" in spec and spec["max_cost"] is not None:
        req.max_cost = _num(spec["max_cost"], "max_cost")
    if "labels" in spec:
        lf = spec["labels"]
        if not isinstance(lf, Mapping):
            raise SpecError('labels must be an object like {"any": ["kick"], "none": ["squat"]}',
                            field="labels")  # fmt: skip
        check_keys(lf, LABEL_KEYS, "labels")
        req.labels.SetInParent()  # present even when empty: parse_spec names what is missing
        for key in ("any", "none"):
            getattr(req.labels, key).extend(
                _str(n, f"labels.{key}") for n in _list(lf.get(key, []), f"labels.{key}")
            )
    return req  # type: ignore[no-any-return]


def _node_json(node: Node) -> dict[str, Any]:
    if isinstance(node, Merge):
        return {"merge": [_node_json(node.a), _node_json(node.b)], "theta": node.theta}
    if isinstance(node, Intersect):
        return {"intersect": [_node_json(o) for o in node.operands]}
    assert isinstance(node, Leaf)
    out: dict[str, Any] = {"index": node.index, "features": list(node.features),
                           "mask_columns": list(node.mask_columns),
                           "mask_cells": [list(c) for c in node.mask_cells],
                           "trim_rest": node.trim_rest, "max_mask_s": node.max_mask_s}  # fmt: skip
    if node.mask_shorter_than_s is not None:
        out["mask_shorter_than_s"] = node.mask_shorter_than_s
    if node.example is not None:
        out["example"] = node.example
    return out


def query_spec_to_proto(qs: QuerySpec, message: type[_Req] | None = None) -> _Req:
    """A parsed `QuerySpec` as a request (every value explicit, examples as objects; an
    example's quantities only for the quantities cost, the one that reads them)."""
    if not (qs.rank and qs.cost == "quantities"):
        qs = qs.with_examples(
            lambda ex: (
                dataclasses.replace(ex, quantities=None)
                if isinstance(ex, BitsExample) and ex.quantities is not None
                else ex
            )
        )
    # the default cost travels as rank = true alone (the request of before rank_cost)
    rank = qs.cost if qs.rank and qs.cost != RANK_COSTS[0] else qs.rank
    spec: dict[str, Any] = {"query": _node_json(qs.query), "rank": rank, "limit": qs.limit,
                            "collapse": qs.collapse}  # fmt: skip
    if qs.example is not None:
        spec["example"] = qs.example
    if qs.max_cost is not None:
        spec["max_cost"] = qs.max_cost
    if qs.labels is not None:
        spec["labels"] = {"any": list(qs.labels.any_of), "none": list(qs.labels.none_of)}
    return spec_to_proto(spec, message)


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _num(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(f"{where} must be a number, got {_show(value)}", field=where)
    return float(value)


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not -(2**31) <= value < 2**31:
        raise SpecError(f"{where} must be an integer, got {_show(value)}", field=where)
    return int(value)


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise SpecError(f"{where} must be a string, got {_show(value)}", field=where)
    return value


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list | tuple):
        raise SpecError(f"{where} must be a list, got {_show(value)}", field=where)
    return list(value)


# --------------------------------------------------------------------------------------
# Query matrices
# --------------------------------------------------------------------------------------
def matrix_to_proto(qm: Any) -> pb.QueryMatrix:
    """A `indexer.query.QueryMatrix` as its message (cells per column, row order kept)."""
    n = len(qm.feature_ids)
    msg = pb.QueryMatrix(index=qm.index, feature_ids=list(qm.feature_ids),
                         selected=list(qm.selected))  # fmt: skip
    for c in qm.columns:
        msg.columns.append("".join(c.cell(i) for i in range(n)))
        msg.max_mask_s.append(float(c.max_mask_s) if c.masked else 0.0)
    return msg


#: The messages of recently sent matrices, by the matrix object's id (the object is kept, so
#: its id is not reused): the engine hands out the same immutable matrix for a repeated query.
_SENT: dict[int, tuple[Any, pb.QueryMatrix]] = {}
_SENT_MAX = 256


def matrix_message(qm: Any) -> pb.QueryMatrix:
    """`matrix_to_proto`, remembered for the same matrix object (threads may race: the
    message made twice is the same message)."""
    hit = _SENT.get(id(qm))
    if hit is not None and hit[0] is qm:
        return hit[1]
    msg = matrix_to_proto(qm)
    if len(_SENT) >= _SENT_MAX:
        _SENT.clear()
    _SENT[id(qm)] = (qm, msg)
    return msg


def matrix_from_proto(msg: pb.QueryMatrix) -> Any:
    """The `indexer.query.QueryMatrix` of a message (without a definition digest: for display
    and comparison, not for searching)."""
    from ..query import Column, QueryMatrix

    n = len(msg.feature_ids)
    if len(msg.max_mask_s) != len(msg.columns):
        raise ValueError("query_matrices: one max_mask_s per column is needed")
    cols = []
    for k, (cells, bound) in enumerate(zip(msg.columns, msg.max_mask_s, strict=True), 1):
        if len(cells) != n or set(cells) - {"0", "1", "*"}:
            raise ValueError(f"query_matrices: column {k} needs {n} cells of '0', '1' or '*'")
        fixed = sum(1 << i for i, ch in enumerate(cells) if ch != "*")
        value = sum(1 << i for i, ch in enumerate(cells) if ch == "1")
        cols.append(Column(fixed, value) if fixed else Column(0, 0, max_mask_s=bound))
    return QueryMatrix(msg.index, tuple(msg.feature_ids), "", tuple(cols), tuple(msg.selected))


def matrix_text(msg: pb.QueryMatrix) -> str:
    """The matrix as ``mocap query`` prints it (`indexer.query.QueryMatrix.to_text`)."""
    return str(matrix_from_proto(msg).to_text())


# --------------------------------------------------------------------------------------
# Results and documents
# --------------------------------------------------------------------------------------
def hit_to_proto(hit: Hit, shard: str = "") -> pb.Hit:
    """A `Hit` as its message (`shard` names the shard that found it)."""
    msg = pb.Hit(doc=hit.doc, path=hit.path, start_s=hit.start_s, end_s=hit.end_s,
                 start_frame=hit.start_frame, end_frame=hit.end_frame, fps=hit.fps,
                 shard=shard or hit.shard)  # fmt: skip
    if hit.cost is not None:
        msg.cost = hit.cost
    return msg


def add_hits(
    container: Any, hits: Sequence[Hit], shard: str = "", shards: Mapping[int, str] | None = None
) -> None:
    """Append `hits` to a repeated ``Hit`` field, each built in place (as `hit_to_proto`
    builds it, without a message made and then copied: half the time for 100 hits).

    `shard` names the shard of every hit; else `shards` maps a hit's ``id`` to its shard;
    else the hit's own ``shard``.
    """
    add = container.add
    for h in hits:
        name = shard or (shards.get(id(h), "") if shards else "") or h.shard
        fps = h.fps
        if h.cost is None:
            add(doc=h.doc, path=h.path, start_s=h.start_frame / fps, end_s=h.end_frame / fps,
                start_frame=h.start_frame, end_frame=h.end_frame, fps=fps, shard=name)  # fmt: skip
        else:
            add(doc=h.doc, path=h.path, start_s=h.start_frame / fps, end_s=h.end_frame / fps,
                start_frame=h.start_frame, end_frame=h.end_frame, fps=fps, shard=name,
                cost=h.cost)  # fmt: skip


def hit_from_proto(msg: pb.Hit) -> Hit:
    """The `Hit` of a message (`Hit.trusted`: protobuf gives the fields their types)."""
    fps = msg.fps
    if not fps > 0:
        fps = msg.end_frame / msg.end_s if msg.end_s > 0 else math.nan
    return Hit.trusted(msg.doc, msg.path, msg.start_frame, msg.end_frame, float(fps),
                       msg.cost if msg.HasField("cost") else None, msg.shard)  # fmt: skip


def result_to_proto(result: QueryResult, message: type[_Req], shard: str = "") -> _Req:
    """A `QueryResult` as a ``SearchShardResponse`` or ``SearchMotionsResponse``."""
    resp: Any = message()
    resp.total_hits = result.total_hits
    add_hits(resp.hits, result.hits, shard)
    resp.query_matrices.extend(matrix_message(m) for m in result.matrices)
    t = result.timings_ms
    resp.timings.retrieval_ms = float(t.get("retrieval", 0.0))
    resp.timings.ranking_ms = float(t.get("ranking", 0.0))
    resp.timings.total_ms = float(t.get("total", 0.0))
    if result.missing_shards and hasattr(resp, "missing_shards"):
        resp.missing_shards.extend(result.missing_shards)
    return resp  # type: ignore[no-any-return]


def result_from_proto(resp: Any, matrices: bool = True) -> QueryResult:
    """The `QueryResult` of a ``SearchShardResponse``/``SearchMotionsResponse``.

    ``matrices=False`` leaves the query matrices out (the query service copies one shard's
    messages through instead of parsing every shard's identical ones).
    """
    t = resp.timings
    timings = {"retrieval": t.retrieval_ms, "ranking": t.ranking_ms, "total": t.total_ms}
    missing = tuple(getattr(resp, "missing_shards", ()))
    qms = tuple(matrix_from_proto(m) for m in resp.query_matrices) if matrices else ()
    return QueryResult(tuple(hit_from_proto(h) for h in resp.hits), int(resp.total_hits), qms,
                       timings, missing)  # fmt: skip


def document_to_proto(doc: Document, labels: list[dict[str, Any]] | None = None) -> pb.Document:
    """A stored `Document` as its message, with its stored `labels` (`labels.stored_labels`)."""
    return pb.Document(doc=doc.doc, path=doc.path, fps=doc.fps, n_frames=doc.frames,
                       n_segments=doc.segments, content_sha256=doc.sha256, format=doc.format,
                       labels=[label_to_proto(r) for r in labels or ()])  # fmt: skip


def label_to_proto(row: Mapping[str, Any]) -> pb.Label:
    """A stored label ``{"label", "query", "start_frame", "end_frame", "cost"}`` as ``Label``."""
    return pb.Label(label=str(row["label"]), query=str(row.get("query", "")),
                    start_frame=int(row["start_frame"]), end_frame=int(row["end_frame"]),
                    cost=float(row["cost"]))  # fmt: skip


def label_from_proto(msg: pb.Label) -> dict[str, Any]:
    """A ``Label`` as ``{"label", "query", "start_frame", "end_frame", "cost"}``."""
    return {"label": msg.label, "query": msg.query, "start_frame": int(msg.start_frame),
            "end_frame": int(msg.end_frame), "cost": float(msg.cost)}  # fmt: skip


def document_from_proto(msg: pb.Document) -> dict[str, Any]:
    """A Document message as the JSON of a document (``doc`` the 16-hex id)."""
    return {
        "doc": msg.doc,
        "path": msg.path,
        "fps": msg.fps,
        "frames": msg.n_frames,
        "segments": msg.n_segments,
        "content_sha256": msg.content_sha256,
        "format": msg.format,
        "labels": [label_from_proto(lb) for lb in msg.labels],
    }
