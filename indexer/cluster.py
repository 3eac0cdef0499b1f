"""Bulk ingest on a Dask distributed cluster: workers read and evaluate, this process commits.

Contract
--------
`ingest_on_cluster` sends every file to the workers of a Dask cluster (``tcp://HOST:8786``, a
running scheduler, or ``local:N``, a `distributed.LocalCluster` of N worker processes started
and stopped here). A worker only runs `indexer.ingest.prepare_task` (read the file, evaluate
the feature set, which travels with each task as its dict, and make the document's file,
`indexer.shard.encode_document`, so a task depends on nothing a worker holds and a worker
needs this package, of the same version, and the files at the same paths, not the
database), a few files a task (`batches`: at most `BATCH_FILES` files and `BATCH_BYTES`
of them, and at least four tasks a worker while there are files enough; a task costs the
scheduler, which runs in this process for ``local:N``, about 4 ms of CPU, as much as a
short take's reading). The results stream back in completion order (``as_completed``),
a task's files in their order, to the calling process, which holds the database's writer
lock and hands each to the caller's store step (`indexer.ingest.Ingest.store`, the one
``mocap index`` uses in every mode). For a served database (``mocap index --server ADDR
--cluster ...``) the workers only read (no feature set: the service evaluates its own on
the poses it receives) and the store step sends each result
to the service (``IngestPrepared``), which holds the writer lock instead.

A worker killed mid-ingest loses nothing: the scheduler reruns the tasks it held on the other
workers, and a task whose future fails anyway (``KilledWorker`` after the task's workers died
too often, data lost with a worker, a cancelled future) is submitted again under a new key, up
to `RESUBMITS` times, before its files are reported failed with the cluster's message. Only a
file's own error (a `Failure` its worker returned) fails it at once.

An address that is neither form is a `ValueError` (`parse_cluster`), a scheduler that does not
answer within Dask's connect timeout a `ConnectionError` (`connect`), both naming
``--cluster``; ``mocap index`` connects before it creates or opens the database, so neither
leaves an empty database behind.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from .ingest import Failure, prepare_batch_task

__all__ = [
    "BATCH_BYTES",
    "BATCH_FILES",
    "RESUBMITS",
    "TASKS_PER_WORKER",
    "batches",
    "cluster_client",
    "connect",
    "connect_timeout_s",
    "ingest_on_cluster",
    "parse_cluster",
]

#: How many times a task whose future failed for the cluster's sake is submitted again.
RESUBMITS = 3

#: Most files, and most bytes of them, one task reads (`batches`). 362 tasks of one file
#: each cost a local cluster's scheduler 1.2-1.4 s of this process's CPU (no-op tasks on 2
#: workers); the shared data's AMC files, 386 frames on average, take 2-6 ms each to read.
BATCH_FILES = 8
BATCH_BYTES = 32 << 20
#: Tasks a worker should get at least (so that a slow or lost worker's share stays small).
TASKS_PER_WORKER = 4


def batches(files: Sequence[Path], workers: int, most: int = BATCH_FILES) -> list[list[Path]]:
    """`files` cut into tasks, in order: each at most `most` files and `BATCH_BYTES` of them
    (a file alone may be larger), and as many files a task as gives every one of `workers`
    at least `TASKS_PER_WORKER` tasks (one file a task when there are few)."""
    per = max(1, min(most, len(files) // (TASKS_PER_WORKER * max(1, workers))))
    out: list[list[Path]] = []
    cur: list[Path] = []
    size = 0
    for f in files:
        try:
            n = Path(f).stat().st_size
        except OSError:  # the worker reports it (this process may not see the file)
            n = 0
        if cur and (len(cur) >= per or size + n > BATCH_BYTES):
            out.append(cur)
            cur, size = [], 0
        cur.append(f)
        size += n
    if cur:
        out.append(cur)
    return out


#: A scheduler address Dask can dial: an optional tcp:// or tls:// scheme, a host (an IPv6
#: one in brackets) and a port.
_ADDRESS = re.compile(r"^(?:(?:tcp|tls)://)?(?:\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(?P<port>\d+)$")


def parse_cluster(spec: str) -> tuple[str, int]:
    """``("address", 0)`` for a scheduler address (``tcp://HOST:PORT``, ``tls://HOST:PORT``
    or a bare ``HOST:PORT``, which Dask reads as tcp), ``("local", N)`` for ``local:N``.

    Raises
    ------
    ValueError
        For ``local:`` without a positive worker count, or anything else that is not a
        scheduler address (the message names ``--cluster`` and the two forms).
    """
    if spec.startswith("local:"):
        n = spec.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--cluster: {spec} needs a worker count N >= 1 (local:N)")
        return "local", int(n)
    m = _ADDRESS.match(spec)
    if m is None or not 1 <= int(m.group("port")) <= 65535:
        raise ValueError(f"--cluster: {spec} is neither tcp://HOST:PORT nor local:N")
    return spec, 0


def connect_timeout_s() -> float:
    """Seconds a scheduler has to answer: Dask's ``distributed.comm.timeouts.connect`` (30 s
    unless configured, e.g. ``DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=5s``)."""
    import dask
    from dask.utils import parse_timedelta

    return float(parse_timedelta(dask.config.get("distributed.comm.timeouts.connect"), "s"))


def connect(address: str, *, timeout_s: float | None = None) -> Any:
    """A `distributed.Client` connected to the scheduler at `address` (the caller closes it).

    Raises
    ------
    ValueError
        For a malformed `address` (`parse_cluster`), or ``local:N``.
    ConnectionError
        When no scheduler answers at `address` within `timeout_s` (default
        `connect_timeout_s`); the message names ``--cluster`` and the address.
    """
    from distributed import Client

    if parse_cluster(address)[1]:
        raise ValueError(f"--cluster: {address} is a local cluster, not a scheduler address")
    wait = connect_timeout_s() if timeout_s is None else timeout_s
    try:
        return Client(address, timeout=wait)
    except OSError:  # Dask's "Timed out trying to connect" (a refused connection is retried)
        raise ConnectionError(
            f"--cluster: no Dask scheduler answers at {address} within {wait:g} s"
        ) from None


@contextlib.contextmanager
def cluster_client(cluster: str) -> Iterator[Any]:
    """A `distributed.Client` of `cluster`, closed on leaving: ``local:N`` a `LocalCluster`
    started here (and stopped on leaving), a scheduler address connected to (`connect`).

    Raises
    ------
    ValueError, ConnectionError
        As `connect`.
    """
    from distributed import Client, LocalCluster

    n_local = parse_cluster(cluster)[1]
    if not n_local:
        with connect(cluster) as client:
            yield client
        return
    import dask
    from mocap_retrieval.plugins.cli import freed_memory_environ

    # every task goes to a worker at once (no queue on the scheduler, which runs in this
    # process and shares its GIL with the store step): a worker starts its next file
    # without waiting for the scheduler. Its heap keeps freed memory for the next file, as
    # this process's does (`plugins._malloc`), where the nanny would have it trimmed
    environ = {f"distributed.nanny.pre-spawn-environ.{k}": v
               for k, v in freed_memory_environ().items()}  # fmt: skip
    with dask.config.set({"distributed.scheduler.worker-saturation": float("inf"), **environ}):
        local = LocalCluster(n_workers=n_local, threads_per_worker=1, processes=True,
                             dashboard_address=None)  # fmt: skip
    try:
        with Client(local) as client:
            yield client
    finally:
        local.close()


def ingest_on_cluster(
    cluster: str | Any,
    feature_set: Any,
    files: Sequence[Path],
    options_for: Callable[[Path], dict[str, Any]],
    store: Callable[[Path, Any], None],
    *,
    identities: dict[Path, Any] | None = None,
    on_done: Callable[[Path], None] | None = None,
    batch: int = BATCH_FILES,
) -> None:
    """Read and evaluate `files` on the cluster; hand each result to `store` here.

    Parameters
    ----------
    cluster : str or distributed.Client
        ``tcp://HOST:PORT`` of a running scheduler, or ``local:N`` (`cluster_client`), or a
        client already connected (``mocap index`` connects before it creates a database).
    feature_set : indexer.feature_set.FeatureSet or None
        The database's feature set (sent to the workers as its dict); None: the workers
        only read (a served database: the service evaluates its own set on the poses).
    files : sequence of Path
        Files not yet in the database.
    options_for : callable
        Reader options of a file (``skeleton`` for AMC).
    store : callable
        ``store(path, result)`` with a `PreparedDocument` or a `Failure`, called in this
        process once per file, in completion order (`indexer.ingest.Ingest.store`).
    identities : dict, optional
        Path -> `Identity` already computed by the caller's skip check.
    on_done : callable, optional
        Called with each file after `store` (progress).
    batch : int
        Most files a task (`batches`); 1 sends every file alone.
    """
    if isinstance(cluster, str):
        with cluster_client(cluster) as client:
            _ingest(client, feature_set, files, options_for, store, identities, on_done, batch)
    else:
        _ingest(cluster, feature_set, files, options_for, store, identities, on_done, batch)


def _ingest(
    client: Any,
    feature_set: Any,
    files: Sequence[Path],
    options_for: Callable[[Path], dict[str, Any]],
    store: Callable[[Path, Any], None],
    identities: dict[Path, Any] | None,
    on_done: Callable[[Path], None] | None,
    batch: int,
) -> None:
    from distributed import as_completed

    fs_dict = None if feature_set is None else feature_set.to_dict()
    digest = "read-only" if feature_set is None else feature_set.digest
    ids = identities or {}

    def submit(part: list[Path], attempt: int) -> Any:
        # workers evaluating for a local database also make the documents' files
        return client.submit(prepare_batch_task, [str(f) for f in part], fs_dict, digest,
                             [options_for(f) for f in part], [ids.get(f) for f in part],
                             fs_dict is not None,
                             key=f"prepare-{digest[:8]}-{attempt}-{part[0]}-{len(part)}",
                             pure=False)  # fmt: skip

    workers = len(client.scheduler_info().get("workers", {}))
    pending = {submit(part, 0): (part, 0) for part in batches(files, workers, batch)}
    queue = as_completed(list(pending))
    for fut in queue:
        part, attempt = pending.pop(fut)
        try:
            preps = fut.result()
        except (Exception, asyncio.CancelledError) as exc:  # lost with its workers
            if attempt < RESUBMITS:
                again = submit(part, attempt + 1)
                pending[again] = (part, attempt + 1)
                queue.add(again)
                continue
            lost = Failure(f"lost on the cluster {attempt + 1} times "
                           f"({type(exc).__name__}: {exc})")  # fmt: skip
            preps = [lost] * len(part)
        finally:
            fut.release()
        for f, prep in zip(part, preps, strict=True):
            store(f, prep)
            if on_done is not None:
                on_done(f)
