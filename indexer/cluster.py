"""Bulk ingest on a Dask distributed cluster: workers read and evaluate, this process commits.

Contract
--------
`ingest_on_cluster` sends every file to the workers of a Dask cluster (``tcp://HOST:8786``, a
running scheduler, or ``local:N``, a `distributed.LocalCluster` of N worker processes started
and stopped here). A worker only runs `indexer.shard.prepare_file` (read the file, evaluate
the feature set, which travels as its dict, so a worker needs this package and the files at
the same paths, not the database); the prepared results stream back in completion order
(``as_completed``) to the calling process, which holds the database's writer lock and commits
each with `Database.add_prepared`. Crash safety and idempotence are the database's: a file
already stored is skipped; a commit interrupted loses at most the uncommitted files, which a
rerun adds. A worker killed mid-ingest loses nothing: the scheduler reruns its tasks on the
others, a task whose worker died too often (``KilledWorker``) is submitted again, up to
`RESUBMITS` times, and only then reported as failed. A reader error is a failure of that one
file, reported by its message, never fatal.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["RESUBMITS", "ingest_on_cluster", "parse_cluster"]

#: How many times a file whose task died with its workers is submitted again.
RESUBMITS = 2
_WORKER_FS: dict[str, Any] = {}


def parse_cluster(spec: str) -> tuple[str, int]:
    """``("address", 0)`` for ``tcp://HOST:PORT`` (or any scheduler address), ``("local", N)``
    for ``local:N``.

    Raises
    ------
    ValueError
        For ``local:`` without a positive worker count.
    """
    if spec.startswith("local:"):
        n = spec.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--cluster local:N needs a worker count N >= 1, got {spec!r}")
        return "local", int(n)
    return spec, 0


def _prepare(path: str, fs_dict: dict[str, Any], digest: str, options: dict[str, Any]) -> Any:
    """Worker: read and evaluate one file; an error comes back as ``("error", message)``."""
    from mocap_retrieval.indexer.feature_set import feature_set_from_dict
    from mocap_retrieval.indexer.shard import prepare_file

    try:
        if digest not in _WORKER_FS:
            _WORKER_FS[digest] = feature_set_from_dict(fs_dict)
        return prepare_file(path, _WORKER_FS[digest], **options)
    except Exception as exc:  # reader errors need not pickle: hand back their message
        return ("error", str(exc) or type(exc).__name__)


def ingest_on_cluster(
    cluster: str,
    db: Any,
    files: Sequence[Path],
    options_for: Callable[[Path], dict[str, Any]],
    *,
    on_done: Callable[[Path], None] | None = None,
) -> tuple[int, int, list[dict[str, str]], int, int]:
    """Read and evaluate `files` on the cluster; commit them to `db` here.

    Parameters
    ----------
    cluster : str
        ``tcp://HOST:PORT`` of a running scheduler, or ``local:N``.
    db : indexer.database.Database
        Opened for writing (this process holds the writer lock).
    files : sequence of Path
        Files not yet in `db`.
    options_for : callable
        Reader options of a file (``skeleton`` for AMC).
    on_done : callable, optional
        Called with each file once it is committed or failed (progress).

    Returns
    -------
    added, skipped, failed, frames, segments
        Documents added, files found already stored, ``[{"path", "error"}]``, frames and
        segments added.
    """
    from distributed import Client, LocalCluster, as_completed

    address, n_local = parse_cluster(cluster)
    fs = db.feature_set
    fs_dict, digest = fs.to_dict(), fs.digest
    local = LocalCluster(n_workers=n_local, threads_per_worker=1, processes=True,
                         dashboard_address=None) if n_local else None  # fmt: skip
    added = skipped = frames = segments = 0
    failed: list[dict[str, str]] = []
    try:
        with Client(local if local is not None else address) as client:
            fs_future = client.scatter(fs_dict, broadcast=True)

            def submit(f: Path, attempt: int) -> Any:
                return client.submit(_prepare, str(f), fs_future, digest, options_for(f),
                                     key=f"prepare-{digest[:8]}-{attempt}-{f}", retries=2,
                                     pure=False)  # fmt: skip

            pending = {submit(f, 0): (f, 0) for f in files}
            queue = as_completed(list(pending))
            for fut in queue:
                f, attempt = pending.pop(fut)
                try:
                    prep = fut.result()
                except Exception as exc:  # the task died with its workers (KilledWorker)
                    if attempt < RESUBMITS:
                        again = submit(f, attempt + 1)
                        pending[again] = (f, attempt + 1)
                        queue.add(again)
                        continue
                    failed.append({"path": str(f), "error": f"{type(exc).__name__}: {exc}"})
                    prep = None
                finally:
                    fut.release()
                if isinstance(prep, tuple):
                    failed.append({"path": str(f), "error": str(prep[1])})
                elif prep is not None:
                    doc, new = db.add_prepared(prep)
                    if new:
                        added += 1
                        frames += int(prep.bits.shape[0])
                        segments += db.document(doc).segments
                    else:
                        skipped += 1
                if on_done is not None:
                    on_done(f)
    finally:
        if local is not None:
            local.close()
    return added, skipped, failed, frames, segments
