"""``mocap bench flow``: stream flow control, the alternatives, under clients that never read.

Why the service bounds its streaming calls (`indexer.rpc._guard`) rather than giving streams a
write timeout or moving to ``grpc.aio``: this measures a good client's unary latency while an
attacker holds `--unread` response streams it never reads, on a toy server of 8 worker
threads (bytes in, bytes out; no mocap code, so only the transport differs):

- ``sync``: the synchronous server, no bound (the service before issue 12);
- ``sync-capped``: the same with streams bounded to a quarter of the workers (the design);
  streams past the bound are refused ``RESOURCE_EXHAUSTED`` at once;
- ``sync-write-timeout``: the synchronous server whose stream handler gives up when a write
  has not completed within `--write-timeout-s`; grpc-python's blocking write cannot be
  interrupted, so the handler can only check between writes (it stops once the blocked write
  returns, which an unread stream's never does before its deadline);
- ``aio``: ``grpc.aio``, where an unread stream is a suspended coroutine.

Each server runs in its own process; the attacker's streams use their own connections. The
row per design: the good client's p50/p99 (ms) and errors over `--pings` calls (timeout 2 s
each; a phase stops at 10 errors), quiet and under attack, and the attacker's streams
admitted. Not in CI.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent import futures
from typing import Any

import grpc
from mocap_retrieval.bench._report import report

__all__ = ["main"]

DESIGNS = ("sync", "sync-capped", "sync-write-timeout", "aio")
WORKERS = 8
CHUNK = b"x" * (64 << 10)
_STREAM, _PING = "/flow.Flow/Stream", "/flow.Flow/Ping"
_raw = {"request_deserializer": None, "response_serializer": None}


def _ping(request: bytes, context: Any) -> bytes:
    return b"ok"


def _sync_server(design: str, write_timeout_s: float) -> tuple[grpc.Server, int]:
    slots = threading.BoundedSemaphore(max(1, WORKERS // 4))

    def stream(request: bytes, context: grpc.ServicerContext) -> Iterator[bytes]:
        capped = design == "sync-capped"
        if capped and not slots.acquire(blocking=False):
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, "streams at their bound")
        try:
            last = time.monotonic()
            while context.is_active():
                now = time.monotonic()
                if design == "sync-write-timeout" and now - last > write_timeout_s:
                    context.abort(grpc.StatusCode.DEADLINE_EXCEEDED, "write timeout")
                last = now
                yield CHUNK  # blocks inside grpc once the client's window is full
        finally:
            if capped:
                slots.release()

    handler = grpc.method_handlers_generic_handler(
        "flow.Flow",
        {
            "Stream": grpc.unary_stream_rpc_method_handler(stream, **_raw),
            "Ping": grpc.unary_unary_rpc_method_handler(_ping, **_raw),
        },
    )
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=WORKERS))
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    return server, port


async def _aio_serve() -> None:
    async def stream(request: bytes, context: Any) -> Any:
        while True:
            yield CHUNK

    async def ping(request: bytes, context: Any) -> bytes:
        return b"ok"

    handler = grpc.method_handlers_generic_handler(
        "flow.Flow",
        {
            "Stream": grpc.unary_stream_rpc_method_handler(stream, **_raw),
            "Ping": grpc.unary_unary_rpc_method_handler(ping, **_raw),
        },
    )
    server = grpc.aio.server()
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    print(port, flush=True)
    await server.wait_for_termination()


def _serve(design: str, write_timeout_s: float) -> None:
    """The server process: prints its port, serves until killed."""
    if design == "aio":
        asyncio.run(_aio_serve())
        return
    server, port = _sync_server(design, write_timeout_s)
    print(port, flush=True)
    server.wait_for_termination()


def _pings(address: str, n: int) -> tuple[list[float], int]:
    """`n` sequential calls (2 s timeout each): latencies (ms) and errors; stops at 10 errors."""
    ms, errors = [], 0
    with grpc.insecure_channel(address) as ch:
        ping = ch.unary_unary(_PING)
        for _ in range(n):
            t = time.perf_counter()
            try:
                ping(b"", timeout=2.0)
                ms.append((time.perf_counter() - t) * 1000)
            except grpc.RpcError:
                errors += 1
                if errors >= 10:  # the server is not answering: no need to wait out the rest
                    break
    return ms, errors


def _pct(values: list[float], q: int) -> float | None:
    """The `q`-th percentile (ms, 3 decimals); None when no call succeeded (JSON null)."""
    if not values:
        return None
    if len(values) < 2:
        return round(values[0], 3)
    return round(statistics.quantiles(values, n=100, method="inclusive")[q - 1], 3)


def _measure(design: str, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "mocap_retrieval.bench.bench_flow", "--serve", design,
           "--write-timeout-s", str(args.write_timeout_s)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    address = f"127.0.0.1:{int(proc.stdout.readline())}"
    channels, calls = [], []
    try:
        _pings(address, 20)  # connect and warm
        quiet, quiet_err = _pings(address, args.pings)
        for _ in range(args.unread):
            ch = grpc.insecure_channel(address)
            channels.append(ch)
            calls.append(ch.unary_stream(_STREAM)(b"", timeout=120.0))  # never read
        time.sleep(1.0)  # let the server fill the windows
        refused = sum(1 for c in calls if c.done())
        loud, loud_err = _pings(address, args.pings)
        return {
            "design": design,
            "unread": args.unread,
            "streams_admitted": args.unread - refused,
            "quiet_p50_ms": _pct(quiet, 50),
            "quiet_p99_ms": _pct(quiet, 99),
            "quiet_errors": quiet_err,
            "attack_p50_ms": _pct(loud, 50),
            "attack_p99_ms": _pct(loud, 99),
            "attack_errors": loud_err,
        }
    finally:
        for c in calls:
            c.cancel()
        for ch in channels:
            ch.close()
        proc.kill()
        proc.wait(timeout=30)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mocap bench flow", description=__doc__)
    p.add_argument("--unread", type=int, default=16, help="attacker's unread streams")
    p.add_argument("--pings", type=int, default=200, help="good client's calls per phase")
    p.add_argument("--write-timeout-s", type=float, default=1.0)
    p.add_argument("--designs", nargs="*", default=list(DESIGNS), choices=DESIGNS)
    p.add_argument("--serve", choices=DESIGNS, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.serve:
        _serve(args.serve, args.write_timeout_s)
        return 0
    t0 = time.perf_counter()
    rows = [_measure(d, args) for d in args.designs]
    title = f"Unary latency with {args.unread} unread streams, {WORKERS} workers"
    report("flow", rows, title=title,
           meta={"seconds": time.perf_counter() - t0, "pings": args.pings,
                 "write_timeout_s": args.write_timeout_s, "workers": WORKERS})  # fmt: skip
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
