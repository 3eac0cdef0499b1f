"""Bulk ingest of motion files into a database opened for writing: one store step, any reader.

Contract
--------
Reading and evaluating a file (`prepare_task`) runs wherever it is cheapest: in this process,
in a pool of worker processes (`ingest_files`) or on a Dask cluster
(`mocap_retrieval.indexer.cluster`). Every result comes back to the one process that holds
the database's writer lock, and every driver hands it to the same `Ingest.store`, which adds
it (`Database.add_prepared`) and keeps the counts ``mocap index`` reports. A file's own error
(unreadable, rejected by its reader, refused by the shard) is a failure of that one file,
reported by its one-line message, never fatal. Crash safety and idempotence are the
database's: a file already stored is skipped by its content key.

A worker needs only the feature set (sent as its dict, evaluated once a process by digest),
the path and the reader options; a file's identity computed by the caller's skip check may
travel with it, so that the file is hashed once. A worker of a local database also makes
the document's file (an `EncodedDocument`, `shard.encode_document`), so that the store step,
which runs in one process for all workers, only writes it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "Failure",
    "Ingest",
    "failure_message",
    "ingest_files",
    "prepare_batch_task",
    "prepare_task",
]

_WORKER_FS: dict[str, Any] = {}


@dataclass(frozen=True)
class Failure:
    """A file that could not be read or evaluated, as its one-line message."""

    message: str


def failure_message(exc: BaseException) -> str:
    """The one-line message of a file's error (a KeyError's own text, not its repr)."""
    if isinstance(exc, KeyError) and exc.args:
        return str(exc.args[0])
    return str(exc) or type(exc).__name__


def prepare_task(
    path: str, fs_dict: dict[str, Any] | None, digest: str, options: dict[str, Any],
    identity: Any = None, encode: bool = False,
) -> Any:  # fmt: skip
    """Worker: read and evaluate one file; a `PreparedDocument` (with `encode`, the
    `EncodedDocument` made of it), or a `Failure`.

    Parameters
    ----------
    path : str
    fs_dict, digest : dict, str
        The feature set as `FeatureSet.to_dict` and its digest (the cache key of this
        process's evaluated feature set); `fs_dict` None: read only, evaluate nothing (a
        document for a service, which evaluates its own set, `document.prepare_file`).
    options : dict
        Reader options of this file.
    identity : indexer.identity.Identity, optional
        The file's identity when the caller already computed it (saves hashing it again).
    encode : bool
        Make the document's file here (`shard.encode_document`), for a local database: the
        process that stores then only writes it, and receives the poses compressed.
    """
    from mocap_retrieval.indexer.shard import encode_document, prepare_file

    try:
        if fs_dict is not None and digest not in _WORKER_FS:
            from mocap_retrieval.indexer.feature_set import feature_set_from_dict

            _WORKER_FS[digest] = feature_set_from_dict(fs_dict)
        fs = None if fs_dict is None else _WORKER_FS[digest]
        prep = prepare_file(path, fs, identity=identity, **options)
        return encode_document(prep) if encode else prep
    except Exception as exc:  # reader errors need not pickle: hand back their message
        return Failure(failure_message(exc))


def prepare_batch_task(
    paths: list[str], fs_dict: dict[str, Any] | None, digest: str,
    options: list[dict[str, Any]], identities: list[Any], encode: bool = False,
) -> list[Any]:  # fmt: skip
    """Worker: `prepare_task` of several files in one task, their results in their order
    (a cluster's task costs its scheduler milliseconds: `cluster.BATCH_FILES`)."""
    return [prepare_task(p, fs_dict, digest, o, i, encode)
            for p, o, i in zip(paths, options, identities, strict=True)]  # fmt: skip


@dataclass
class Ingest:
    """The store step of ``mocap index``: adds prepared files to `db`, counts what happened.

    Parameters
    ----------
    db : indexer.database.Database
        Opened for writing by this process; or what `store` asks of one (``add_prepared``,
        ``document(doc).segments``) done elsewhere: a served database's, whose refusal of
        one file is a `ShardError` too (``mocap index --server ADDR --cluster``).
    """

    db: Any
    added: int = 0
    skipped: int = 0
    frames: int = 0
    segments: int = 0
    failed: list[dict[str, str]] = field(default_factory=list)

    def store(self, path: Path, prep: Any) -> None:
        """Add one result (a `PreparedDocument`, an `EncodedDocument` or a `Failure`) of file
        `path`."""
        if isinstance(prep, Failure):
            self.failed.append({"path": str(path), "error": prep.message})
            return
        from mocap_retrieval.indexer.shard import ShardError

        try:
            doc, new = self.db.add_prepared(prep)
        except ShardError as exc:  # e.g. a digest collision: that file fails, the run goes on
            self.failed.append({"path": str(path), "error": failure_message(exc)})
            return  # (an OSError, a disk that cannot store, ends the run)
        if new:
            self.added += 1
            self.frames += int(prep.bits.shape[0])
            self.segments += self.db.document(doc).segments
        else:
            self.skipped += 1


def _fork_context() -> Any:
    """Fork where it is safe and the default (Linux): workers inherit the loaded kernels."""
    import multiprocessing
    import sys

    return multiprocessing.get_context("fork") if sys.platform == "linux" else None


def ingest_files(
    ingest: Ingest,
    files: Sequence[Path],
    options_for: Callable[[Path], dict[str, Any]],
    *,
    jobs: int = 1,
    identities: dict[Path, Any] | None = None,
    on_done: Callable[[Path], None] | None = None,
) -> None:
    """Read and evaluate `files` here (``jobs=1``) or in `jobs` worker processes; store each
    result with `ingest` in this process, in completion order.

    Parameters
    ----------
    identities : dict, optional
        Path -> `Identity` already computed (by the skip check).
    on_done : callable, optional
        Called with each file once it is stored or failed (progress).
    """
    fs = ingest.db.feature_set
    fs_dict, digest = fs.to_dict(), fs.digest
    ids = identities or {}
    if jobs <= 1:
        _WORKER_FS.setdefault(digest, fs)
        for f in files:
            ingest.store(f, prepare_task(str(f), fs_dict, digest, options_for(f), ids.get(f)))
            if on_done is not None:
                on_done(f)
        return
    # The first file is read here before the pool starts: its reader's modules and numba
    # kernels (seconds of CPU a process) are then loaded once, and forked workers share them.
    _WORKER_FS.setdefault(digest, fs)
    first = files[0] if files else None
    early = None
    if first is not None:
        early = prepare_task(str(first), fs_dict, digest, options_for(first), ids.get(first))
    # the workers also make each document's file: this process, which stores every result,
    # then only writes it (its store step was the pool's bottleneck), and unpickles the
    # poses compressed
    with ProcessPoolExecutor(max_workers=jobs, mp_context=_fork_context()) as pool:
        futures = {
            pool.submit(prepare_task, str(f), fs_dict, digest, options_for(f), ids.get(f),
                        True): f
            for f in files[1:]
        }  # fmt: skip
        if first is not None:
            ingest.store(first, early)
            if on_done is not None:
                on_done(first)
        for fut in as_completed(futures):
            f = futures[fut]
            try:
                prep = fut.result()
            except Exception as exc:  # a worker process died (BrokenProcessPool)
                prep = Failure(failure_message(exc))
            ingest.store(f, prep)
            if on_done is not None:
                on_done(f)
