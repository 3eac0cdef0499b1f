"""A stored document as every API shows it, and a file read and evaluated, ready to store.

`Document` is a shard catalogue's row (what ``mocap list``, ListMotions and hits name);
`PreparedDocument` is what `prepare_file` gives: a file read by its format plugin and every
feature of a feature set evaluated on it, in a worker process, pickled to the process that
stores it (`indexer.ingest`). `EncodedDocument` is one with its document file already made
(`indexer.shard.encode_document`): what a worker feeding a local database sends instead, its
poses compressed. `_pack`/`_unpack` are the stored bits bundle's bit layout (little bit
order, one row of bytes per frame).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .feature_set import FeatureSet
from .identity import Identity, file_identity

if TYPE_CHECKING:
    from mocap_retrieval.plugins import SourceSkeleton

__all__ = ["Document", "EncodedDocument", "PreparedDocument", "prepare_file"]


@dataclass(frozen=True)
class Document:
    """A stored document, as every API shows it.

    Parameters
    ----------
    doc : str
        Its id: 16 hex digits of its content digest (`mocap_retrieval.indexer.identity`).
    path : str
        The path it was first added from.
    sha256 : str
        Digest of the file's bytes.
    format : str
    frames : int
    fps : float
    hl : float or None
        Humerus length, metres.
    joints : tuple of str
    segments : int
        Segments over all indexes of the shard's feature set.
    added : float
        Unix time.
    options : str
        The reader options, JSON.
    key : str
        The full content key (sha256 hex) the id is a prefix of.
    """

    doc: str
    path: str
    sha256: str
    format: str
    frames: int
    fps: float
    hl: float | None
    joints: tuple[str, ...]
    segments: int
    added: float
    options: str
    key: str

    @property
    def seconds(self) -> float:
        return self.frames / self.fps

    def to_json(self) -> dict[str, Any]:
        """The document as JSON (``joints`` a list)."""
        out = asdict(self)
        out["joints"] = list(self.joints)
        return out


@dataclass(frozen=True, eq=False)
class _DocumentFields:
    """What `PreparedDocument` and `EncodedDocument` both carry, first in their field order
    (documented on `PreparedDocument`)."""

    path: str
    doc: str
    key: str
    sha256: str
    format: str
    fps: float
    hl: float
    bits: np.ndarray


@dataclass(frozen=True, eq=False)
class PreparedDocument(_DocumentFields):
    """A file read and evaluated, ready to be stored (built in worker processes).

    Parameters
    ----------
    path : str
    doc : str
        The document id.
    key : str
        Content key: sha256 of the file's content, the reader options and the skeleton.
    sha256 : str
        sha256 of the file's content.
    format : str
    fps : float
    hl : float
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
        All features of the feature set, in its `all_ids` order.
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres
    joint_names : tuple of str
    options : str
        The reader options as JSON.
    added : float, optional
        Unix time it was first added (a reshard or migration keeps it); None: now.
    skeleton : SourceSkeleton, optional
        The source skeleton in joint convention (`mocap_retrieval.plugins.export`), all
        frames; None when the source has none (C3D, sketches, feature bits).
    """

    positions: np.ndarray
    joint_names: tuple[str, ...]
    options: str
    added: float | None = None
    skeleton: SourceSkeleton | None = None


@dataclass(frozen=True, eq=False)
class EncodedDocument(_DocumentFields):
    """A `PreparedDocument` whose document file is made (`indexer.shard.encode_document`).

    The store step then only writes `data` and the document's row: a worker does the
    encoding, and sends the poses compressed (about 0.6 of their arrays' bytes on the shared
    AMC takes) instead of the arrays. Fields as `PreparedDocument`'s, without ``positions``
    and ``skeleton``.

    Parameters
    ----------
    data : bytes
        The document file (``docs/<key>.doc``: the bits and poses bundles as its two parts).
    """

    joint_names: tuple[str, ...]
    options: str
    data: bytes
    added: float | None = None


def prepare_file(
    path: str | Path, feature_set: FeatureSet | None, *, identity: Identity | None = None,
    **reader_options: Any,
) -> PreparedDocument:  # fmt: skip
    """Read a motion file and evaluate every feature of `feature_set` on it.

    Parameters
    ----------
    path : str or Path
    feature_set : FeatureSet or None
        None: read only, no feature evaluated (bits of shape ``(n_frames, 0)``), for a
        document sent to a service, which evaluates its own (``IngestPrepared``).
    identity : Identity, optional
        The file's identity with these options when the caller computed it already (a skip
        check); it is computed here otherwise.
    **reader_options
        Passed to `mocap_retrieval.plugins.read_motion` (e.g. ``skeleton=``).

    Raises
    ------
    MotionFormatError, FeatureUnavailableError, OSError
        When the file cannot be read or its features cannot be evaluated.
    """
    from mocap_retrieval.plugins import read_motion
    from mocap_retrieval.plugins.export import joint_convention

    from .features import evaluate_features

    path = Path(path)
    ident = file_identity(path, reader_options) if identity is None else identity
    found = {} if ident.skeleton is None else {"skeleton": ident.skeleton}  # searched once
    motion = read_motion(path, **(found | reader_options))
    features = () if feature_set is None else feature_set.features
    bits = np.asarray(evaluate_features(motion, features), dtype=bool)
    fmt = str(motion.source.get("format", path.suffix.lstrip(".")))
    return PreparedDocument(
        path=str(path),
        doc=ident.doc,
        key=ident.key,
        sha256=ident.sha256,
        format=fmt,
        fps=float(motion.fps),
        hl=float(motion.hl),
        bits=bits,
        positions=np.asarray(motion.positions, dtype=np.float32),
        joint_names=tuple(motion.joint_names),
        options=ident.options,
        skeleton=joint_convention(motion.skeleton, fmt),
    )


def _pack(bits: np.ndarray) -> np.ndarray:
    return np.packbits(np.asarray(bits, dtype=bool), axis=1, bitorder="little")


def _unpack(packed: np.ndarray, n_features: int) -> np.ndarray:
    return np.unpackbits(packed, axis=1, count=n_features, bitorder="little").astype(bool)
