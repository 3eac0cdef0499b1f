"""``IngestPrepared`` on the wire: a motion file read by the client, as a header and one body.

Contract
--------
A client that read a file itself (a Dask worker of ``mocap index --server ADDR --cluster``)
sends a `PreparedHeader` (the document's identity, its metadata and the shapes of its
arrays) and then the *body* in chunks: the arrays as little-endian float32, in the order
`proto/mocap/common/v1/common.proto` gives (positions; with a skeleton its offsets, local
rotations and root translations), optionally as one zstandard frame. No feature bits travel:
the shard evaluates its own feature set on the positions (`ShardStore.ingest_prepared`), so
a client cannot plant bits that do not follow from the poses it sent.

The identity (id, content key, file digest) is the client's claim: only its form is checked
(hex digits, the id the first `identity.DOC_ID_DIGITS` of the key), which is why the call
needs the ``admin`` role. Everything else is checked before it is used, by the one set of
rules here, on the front door and again on the shard (which trusts no caller):

- `check_prepared_header`: identity form, names and options bounded, frames >= 1, shapes
  consistent; the arrays' size (and the body's) at most ``limits.max_ingest_bytes``
  (``INGEST_TOO_LARGE``, the rule of ``IngestMotion``);
- `body_chunks`: only chunks after the header, adding up to exactly ``body_bytes``;
- `decode_prepared`: the body decompressed into no more than the arrays' size, split into
  the arrays, none infinite (NaN only in positions, where it marks an unmeasured joint).

Any other refusal is ``MALFORMED_REQUEST`` naming the field. `prepared_messages` is the
client's side (and the front door's, forwarding to a shard): the same chunking both ways.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import MocapError
from ..identity import DOC_ID_DIGITS

if TYPE_CHECKING:
    from ..document import PreparedDocument
    from ._transport import Limits

__all__ = [
    "CHUNK_BYTES",
    "body_chunks",
    "body_messages",
    "check_prepared_header",
    "decode_prepared",
    "prepared_messages",
    "stream_header",
]

#: Bytes of body per chunk message (1 MiB suits gRPC, as IngestMotion's chunks).
CHUNK_BYTES = 1 << 20
_HEX64 = re.compile(r"[0-9a-f]{64}")
#: Longest reader options (JSON) and format name a document may carry, characters.
_MAX_OPTIONS = 4096
_MAX_NAME = 200
#: Joints and bones a prepared document may have (the canonical skeleton has 31 joints; a
#: BVH or C3D source skeleton a few hundred at the most).
_MAX_JOINTS = 1024
_F32 = np.dtype("<f4")


def stream_header(parts: Iterator[Any]) -> Any:
    """The header of a client stream's first message (``IngestMotion``, ``IngestFile``,
    ``IngestPrepared``: one rule), else ``MALFORMED_REQUEST``."""
    first = next(parts, None)
    if first is None or first.WhichOneof("part") != "header":
        raise MocapError("an ingest stream starts with a header", field="header")
    return first.header


def _malformed(message: str, field: str) -> MocapError:
    return MocapError(message, reason="MALFORMED_REQUEST", field=field)


def _shapes(h: Any) -> list[tuple[str, tuple[int, ...]]]:
    """The body's arrays in order: (name, shape)."""
    n, j, b = int(h.n_frames), len(h.joint_names), len(h.bone_names)
    out: list[tuple[str, tuple[int, ...]]] = [("positions", (n, j, 3))]
    if b:
        out += [("offsets", (b, 3)), ("local_rotations", (n, b, 4)),
                ("root_translations", (n, 3))]  # fmt: skip
    return out


def check_prepared_header(h: Any, limits: Limits) -> int:
    """Check a `PreparedHeader` (see the module docstring); the arrays' size in bytes.

    Raises
    ------
    MocapError
        ``MALFORMED_REQUEST`` (metadata ``field``) or ``INGEST_TOO_LARGE``.
    """
    for field in ("key", "content_sha256"):
        if not _HEX64.fullmatch(getattr(h, field)):
            raise _malformed(f"{field} must be 64 lowercase hex digits (a sha256)", field)
    if h.doc != h.key[:DOC_ID_DIGITS]:
        raise _malformed(f"doc {h.doc[:40]!r} is not the id of key {h.key} (its first "
                         f"{DOC_ID_DIGITS} hex digits)", "doc")  # fmt: skip
    if not 0 < len(h.format) <= _MAX_NAME:
        raise _malformed(f"format must hold 1 to {_MAX_NAME} characters", "format")
    if len(h.options) > _MAX_OPTIONS:
        raise _malformed(f"options may hold at most {_MAX_OPTIONS} characters", "options")
    try:
        options = json.loads(h.options or "{}")
    except ValueError:
        options = None
    if not isinstance(options, dict):
        raise _malformed("options must be a JSON object (the reader options)", "options")
    if not (math.isfinite(h.fps) and h.fps > 0):
        raise _malformed(f"fps must be a positive number, got {h.fps!r}", "fps")
    if not (math.isnan(h.hl) or (math.isfinite(h.hl) and h.hl > 0)):
        raise _malformed(f"hl must be a positive length in metres or NaN, got {h.hl!r}", "hl")
    if h.n_frames < 1:
        raise _malformed(f"n_frames must be at least 1, got {h.n_frames}", "n_frames")
    for field in ("joint_names", "bone_names"):
        names = getattr(h, field)
        if len(names) > _MAX_JOINTS or any(not 0 < len(s) <= _MAX_NAME for s in names):
            raise _malformed(f"{field} must hold at most {_MAX_JOINTS} names of 1 to "
                             f"{_MAX_NAME} characters", field)  # fmt: skip
    if not h.joint_names:
        raise _malformed("joint_names must name the positions' joints", "joint_names")
    if len(h.bone_parents) != len(h.bone_names):
        raise _malformed(f"bone_parents has {len(h.bone_parents)} entries for "
                         f"{len(h.bone_names)} bones", "bone_parents")  # fmt: skip
    if h.compression not in ("", "zstd"):
        raise _malformed(f"compression {h.compression[:40]!r} is not '' or 'zstd'",
                         "compression")  # fmt: skip
    raw = sum(4 * math.prod(shape) for _, shape in _shapes(h))
    limits.check_ingest(raw)  # the arrays, as the rule of an uploaded file's size
    limits.check_ingest(h.body_bytes)
    if h.body_bytes < 1 or (not h.compression and h.body_bytes != raw):
        raise _malformed(f"body_bytes {h.body_bytes} does not fit the arrays' {raw} bytes",
                         "body_bytes")  # fmt: skip
    return raw


def body_chunks(h: Any, parts: Iterator[Any], limits: Limits) -> Iterator[bytes]:
    """The body's chunks of an ``IngestPrepared`` stream after its header, checked (see the
    module docstring) as they arrive: no more than ``body_bytes``, and exactly that."""
    total = 0
    for part in parts:
        if part.WhichOneof("part") != "chunk":
            raise _malformed("only chunks may follow the header", "chunk")
        total += len(part.chunk)
        if total > h.body_bytes:
            raise _malformed(f"the chunks hold more than the header's body_bytes "
                             f"({h.body_bytes})", "chunk")  # fmt: skip
        limits.check_ingest(total)
        yield part.chunk
    if total != h.body_bytes:
        raise _malformed(f"the chunks hold {total} bytes, not the header's body_bytes "
                         f"({h.body_bytes}): a truncated stream?", "chunk")  # fmt: skip


def decode_prepared(h: Any, body: bytes, raw: int) -> PreparedDocument:
    """The `PreparedDocument` of a checked header and its whole body, with *no* feature bits
    (shape ``(n_frames, 0)``: the shard evaluates its own; see the module docstring).

    `raw` is what `check_prepared_header` returned. The stored path is the client's name as
    sent (the shard cleans it, `shard_store.display_path`).
    """
    from mocap_retrieval.plugins import SourceSkeleton

    from ..document import PreparedDocument

    if h.compression == "zstd":
        import zstandard

        try:
            size = zstandard.frame_content_size(body)  # -1: not stated (a streamed frame)
            if size not in (-1, raw):
                raise _malformed(f"the body decompresses to {size} bytes, not the arrays' "
                                 f"{raw}", "chunk")  # fmt: skip
            # never more than the arrays' size: a small body cannot expand without bound
            body = zstandard.ZstdDecompressor().decompress(body, max_output_size=raw)
        except zstandard.ZstdError as exc:
            raise _malformed(f"the body is not a zstandard frame of {raw} bytes ({exc})",
                             "chunk") from None  # fmt: skip
    if len(body) != raw:
        raise _malformed(f"the body holds {len(body)} bytes, not the arrays' {raw}", "chunk")
    arrays: dict[str, np.ndarray] = {}
    at = 0
    for name, shape in _shapes(h):
        n = math.prod(shape)
        a = np.frombuffer(body, _F32, n, at).reshape(shape).astype(np.float32)
        at += 4 * n
        bad = np.isinf(a) if name == "positions" else ~np.isfinite(a)
        if bad.any():
            what = "infinite" if name == "positions" else "not finite"
            raise _malformed(f"{name} holds values that are {what}", name)
        arrays[name] = a
    skeleton = None
    if h.bone_names:
        try:
            skeleton = SourceSkeleton(tuple(h.bone_names), np.array(h.bone_parents, np.int32),
                                      arrays["offsets"], arrays["local_rotations"],
                                      arrays["root_translations"])  # fmt: skip
        except ValueError as exc:
            raise _malformed(f"the skeleton is not valid: {exc}", "bone_parents") from None
    n_frames = int(h.n_frames)
    return PreparedDocument(
        path=h.path, doc=h.doc, key=h.key, sha256=h.content_sha256, format=h.format,
        fps=float(h.fps), hl=float(h.hl), bits=np.zeros((n_frames, 0), bool),
        positions=arrays["positions"], joint_names=tuple(h.joint_names),
        options=h.options or "{}", skeleton=skeleton,
    )  # fmt: skip


def prepared_messages(
    prep: PreparedDocument, request: Any, header_type: Any, *, compression: str = "zstd"
) -> Iterator[Any]:
    """The ``IngestPrepared`` stream of a `PreparedDocument`: messages of type `request`, a
    `header_type` (``PreparedHeader``) first, then the body in `CHUNK_BYTES` chunks.

    Its feature bits are not sent (the service evaluates its own). A skeleton is sent only
    when the shard would store it: offsets, rotations and translations of every frame.
    """
    from ..shard import _skeleton_arrays

    n = int(prep.positions.shape[0])
    h = header_type(path=prep.path, doc=prep.doc, key=prep.key, content_sha256=prep.sha256,
                    format=prep.format, fps=prep.fps, hl=prep.hl,
                    joint_names=list(prep.joint_names), options=prep.options, n_frames=n,
                    compression=compression)  # fmt: skip
    arrays = [prep.positions]
    skel = _skeleton_arrays(prep.skeleton, n)  # what the shard stores, or nothing
    if skel:
        h.bone_names.extend(str(b) for b in skel["skeleton/names"])
        h.bone_parents.extend(int(b) for b in skel["skeleton/parents"])
        arrays += [skel[f"skeleton/{k}"] for k in ("offsets", "local_rotations",
                                                   "root_translations")]  # fmt: skip
    body = b"".join(np.ascontiguousarray(a, _F32).tobytes() for a in arrays)
    if compression == "zstd":
        import zstandard

        body = zstandard.ZstdCompressor(level=1).compress(body)  # level 1: what storage uses
    h.body_bytes = len(body)
    return body_messages(request, h, body)


def body_messages(request: Any, header: Any, body: bytes) -> Iterator[Any]:
    """`header`, then `body` in `CHUNK_BYTES` chunks, as messages of type `request`."""
    yield request(header=header)
    for k in range(0, len(body), CHUNK_BYTES):
        yield request(chunk=body[k : k + CHUNK_BYTES])
