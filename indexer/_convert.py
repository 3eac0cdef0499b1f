"""Conversions between the JSON query SPEC / hit dicts of ``cli.md`` and mocap.v1 messages.

Both servers and the command-line client use these, so a SPEC means the same thing embedded
and through ``--server``. Arrays travel as raw little-endian bytes: feature bits packed with
``numpy.packbits`` row-major over ``(n_frames, n_features)``, poses as float32
``(n_frames, n_joints, 3)``. Malformed input raises ``ValueError`` naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from mocap.common.v1 import common_pb2 as pb

__all__ = [
    "bits_from_proto",
    "bits_to_proto",
    "document_from_proto",
    "example_from_proto",
    "example_to_proto",
    "hit_from_proto",
    "hit_to_proto",
    "matrix_from_proto",
    "matrix_text",
    "matrix_to_proto",
    "node_depth",
    "node_from_proto",
    "node_to_proto",
    "poses_from_proto",
    "poses_to_proto",
]

_LEAF_KEYS = {
    "index",
    "features",
    "mask_columns",
    "mask_cells",
    "mask_shorter_than_s",
    "trim_rest",
    "max_mask_s",
    "example",
}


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
) -> pb.Poses:
    """Poses message; `positions` shape=(n_frames, n_joints, 3), float32, metres."""
    pos = np.ascontiguousarray(positions, dtype="<f4")
    if pos.ndim != 3 or pos.shape[1:] != (len(joint_names), 3):
        raise ValueError(f"positions must be (n, {len(joint_names)}, 3), got {pos.shape}")
    return pb.Poses(
        fps=float(fps),
        joint_names=list(joint_names),
        n_frames=pos.shape[0],
        positions=pos.tobytes(),
        hl=float(hl),
        start_frame=start_frame,
    )


def poses_from_proto(msg: pb.Poses) -> np.ndarray:
    """Positions of a Poses message: shape=(n_frames, n_joints, 3), float32, metres."""
    n, j = int(msg.n_frames), len(msg.joint_names)
    if n < 0 or len(msg.positions) != n * j * 12:
        raise ValueError(f"poses: {len(msg.positions)} bytes do not hold {n} x {j} x 3 float32")
    return np.frombuffer(msg.positions, dtype="<f4").reshape(n, j, 3).astype(np.float32)


# --------------------------------------------------------------------------------------
# Examples and query expressions
# --------------------------------------------------------------------------------------
def example_to_proto(spec: Mapping[str, Any]) -> pb.Example:
    """An ``example`` of a SPEC (path, doc or sketch; poses/features as messages)."""
    if not isinstance(spec, Mapping):
        raise ValueError(f"example must be an object, got {type(spec).__name__}")
    msg = pb.Example()
    sources = [k for k in ("path", "doc", "sketch", "poses", "features") if k in spec]
    if len(sources) != 1:
        raise ValueError(
            "example needs exactly one of 'path', 'doc', 'sketch' "
            f"(got {', '.join(sources) or 'none'})"
        )
    src = sources[0]
    value = spec[src]
    if src in ("poses", "features"):
        getattr(msg, src).CopyFrom(value)
    else:
        setattr(msg, src, str(value))
    for key in ("start_s", "end_s"):
        if spec.get(key) is not None:
            setattr(msg, key, _number(spec[key], f"example.{key}"))
    if spec.get("skeleton"):
        msg.skeleton = str(spec["skeleton"])
    unknown = set(spec) - {"path", "doc", "sketch", "poses", "features", "start_s", "end_s"}
    unknown -= {"skeleton"}
    if unknown:
        raise ValueError(f"example has unknown fields {sorted(unknown)}")
    return msg


def example_from_proto(msg: pb.Example) -> dict[str, Any]:
    """The SPEC form of an Example (``features``/``poses`` stay messages)."""
    src = msg.WhichOneof("source")
    if src is None:
        raise ValueError("example has no source: set one of path, doc, sketch, poses, features")
    out: dict[str, Any] = {src: getattr(msg, src)}
    if msg.HasField("start_s"):
        out["start_s"] = msg.start_s
    if msg.HasField("end_s"):
        out["end_s"] = msg.end_s
    if msg.skeleton:
        out["skeleton"] = msg.skeleton
    return out


def node_to_proto(spec: Mapping[str, Any]) -> pb.QueryNode:
    """A SPEC ``query`` node (leaf, ``merge`` or ``intersect``) as a QueryNode."""
    if not isinstance(spec, Mapping):
        raise ValueError(f"a query node must be an object, got {type(spec).__name__}")
    node = pb.QueryNode()
    if "merge" in spec:
        parts = spec["merge"]
        if not isinstance(parts, list) or len(parts) != 2:
            raise ValueError("merge needs a list of exactly two query nodes [A, B]")
        node.merge.a.CopyFrom(node_to_proto(parts[0]))
        node.merge.b.CopyFrom(node_to_proto(parts[1]))
        node.merge.theta = _number(spec.get("theta", 0.5), "merge.theta")
        return node
    if "intersect" in spec:
        parts = spec["intersect"]
        if not isinstance(parts, list) or len(parts) < 2:
            raise ValueError("intersect needs a list of at least two query nodes")
        node.intersect.operands.extend(node_to_proto(p) for p in parts)
        return node
    unknown = set(spec) - _LEAF_KEYS
    if unknown:
        raise ValueError(f"query leaf has unknown fields {sorted(unknown)}")
    if "index" not in spec:
        raise ValueError("a query leaf needs 'index' (or use 'merge'/'intersect')")
    leaf = node.leaf
    leaf.index = str(spec["index"])
    feats = spec.get("features", [])
    if not isinstance(feats, list):
        raise ValueError("query leaf 'features' must be a list of feature ids")
    leaf.features.extend(str(f) for f in feats)
    leaf.mask_columns.extend(_int(c, "mask_columns") for c in spec.get("mask_columns", []))
    for cell in spec.get("mask_cells", []):
        if not isinstance(cell, list | tuple) or len(cell) != 2:
            raise ValueError("mask_cells entries are [feature, column]")
        leaf.mask_cells.add(feature=str(cell[0]), column=_int(cell[1], "mask_cells column"))
    for key in ("mask_shorter_than_s", "max_mask_s"):
        if spec.get(key) is not None:
            setattr(leaf, key, _number(spec[key], key))
    leaf.trim_rest = bool(spec.get("trim_rest", False))
    if spec.get("example") is not None:
        leaf.example.CopyFrom(example_to_proto(spec["example"]))
    return node


def node_from_proto(node: pb.QueryNode) -> dict[str, Any]:
    """The SPEC form of a QueryNode (leaf examples as `example_from_proto` dicts)."""
    kind = node.WhichOneof("node")
    if kind == "merge":
        m = node.merge
        return {"merge": [node_from_proto(m.a), node_from_proto(m.b)], "theta": m.theta}
    if kind == "intersect":
        if len(node.intersect.operands) < 2:
            raise ValueError("intersect needs at least two operands")
        return {"intersect": [node_from_proto(o) for o in node.intersect.operands]}
    if kind != "leaf":
        raise ValueError("query node is empty: set one of leaf, merge, intersect")
    leaf = node.leaf
    out: dict[str, Any] = {"index": leaf.index, "features": list(leaf.features)}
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


def node_depth(node: pb.QueryNode, limit: int = 1_000) -> int:
    """Depth of a query expression (a leaf is 1); stops counting past `limit`."""
    stack = [(node, 1)]
    deepest = 0
    while stack:
        n, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            return deepest
        kind = n.WhichOneof("node")
        if kind == "merge":
            stack += [(n.merge.a, d + 1), (n.merge.b, d + 1)]
        elif kind == "intersect":
            stack += [(o, d + 1) for o in n.intersect.operands]
    return deepest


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


def matrix_from_proto(msg: pb.QueryMatrix) -> Any:
    """The `indexer.query.QueryMatrix` of a message (without a definition digest: for display
    and comparison, not for searching)."""
    from .query import Column, QueryMatrix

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
# Hits and documents
# --------------------------------------------------------------------------------------
def hit_to_proto(hit: Mapping[str, Any], shard: str = "") -> pb.Hit:
    """A hit dict (``cli.md``) as a Hit message."""
    msg = pb.Hit(
        doc=str(hit["doc"]),
        path=str(hit.get("path") or ""),
        start_s=float(hit["start_s"]),
        end_s=float(hit["end_s"]),
        start_frame=int(hit["start_frame"]),
        end_frame=int(hit["end_frame"]),
        shard=shard,
    )
    if hit.get("cost") is not None:
        msg.cost = float(hit["cost"])
    return msg


def hit_from_proto(msg: pb.Hit) -> dict[str, Any]:
    """The ``cli.md`` dict of a Hit (``doc`` an int when it is one)."""
    return {
        "doc": _doc_value(msg.doc),
        "path": msg.path,
        "start_s": msg.start_s,
        "end_s": msg.end_s,
        "start_frame": msg.start_frame,
        "end_frame": msg.end_frame,
        "cost": msg.cost if msg.HasField("cost") else None,
    }


def document_from_proto(msg: pb.Document) -> dict[str, Any]:
    """A Document message as a plain dict."""
    return {
        "doc": _doc_value(msg.doc),
        "path": msg.path,
        "fps": msg.fps,
        "frames": msg.n_frames,
        "segments": msg.n_segments,
        "content_sha256": msg.content_sha256,
        "format": msg.format,
    }


def _doc_value(doc: str) -> int | str:
    return int(doc) if doc.isdigit() else doc


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)
