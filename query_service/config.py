"""The query service's configuration: a TOML file (or the defaults of ``mocap serve``).

::

    [service]
    listen = "127.0.0.1:50051"     # loopback by default; "0.0.0.0:50051" to serve a network
    roots = ["/data/mocap"]         # folders whose files clients may name by path
    shard_timeout_s = 5.0           # per-shard deadline of a search (capped by the call's)
    missing_shards = "partial"      # or "fail": the default per-request policy
    shard_token = "..."             # token the service presents to its shards
    default_timeout_s = 30.0        # what a call without a deadline may take
    keepalive_time_s = 60.0         # ping idle connections this often ...
    keepalive_timeout_s = 20.0      # ... and close those that do not answer (half-open)
    max_connection_idle_s = 300.0   # close a connection without calls for this long
    max_connection_age_s = 1800.0   # close any connection this old (clients reconnect) ...
    max_connection_age_grace_s = 60.0  # ... after its running calls had this long
    handshake_timeout_s = 10.0      # close a connection that never completes its handshake
    in_process_shards = false       # serve the local shards ("path") in this process, not
                                    # as child processes (faster; a crash takes all down)
    workers = 1                     # processes serving the port (SO_REUSEPORT), each with
                                    # the local shards in process; > 1: in_process_shards
    learned_columns_at_start = true # local shards build their template columns as they
                                    # start (else on the first learned query)

    [tokens]                        # bearer token = role (read | write | admin)
    "s3cret-reader" = "read"

    [limits]                        # see indexer.rpc.Limits; feed spec.Limits and example_bits
    max_hits = 10000
    max_query_depth = 16            # at most 16, the embedded bound
    max_example_frames = 14400
    max_ingest_bytes = 268435456
    max_message_bytes = 67108864
    max_streams = 8                 # streaming calls at once (default: workers / 4) ...
    max_streams_per_client = 4      # ... from one client: token, else host (default: max_streams)
    max_concurrent_streams = 100    # calls per connection (HTTP/2 streams)
    max_concurrent_rpcs = 256       # calls running or queued (default: 8 per worker)
    max_connections = 0             # connections at once; more are closed (0: 3/4 of the fd limit)
    fd_headroom = 64                # refuse new calls (SERVER_BUSY) this close to the fd limit
    max_example_bytes = 67108864    # an example file (from stat, before reading) or poses
    max_inflight_bytes = 4294967296 # memory budget of the requests in flight (per process)
    parse_memory_bytes = 3221225472 # RLIMIT_AS of the process reading an untrusted file
    parse_cpu_s = 60                # RLIMIT_CPU of that process

    [tls]                           # PEM files; clients then need the CA
    cert = "server.pem"
    key = "server.key"

    [[shards]]                      # a shard on another machine
    name = "shard-0"
    address = "10.0.0.5:50061"
    tls_ca = "shards-ca.pem"        # speak TLS to it, trusting this CA (else plaintext)
    tls_server_name = "shard0.lan"  # the name its certificate carries, if not the address's

    [[shards]]                      # a local shard process that `mocap serve` starts
    name = "shard-1"
    path = "shards/shard-1"         # relative to the config file's folder

    feature_set = "my_features.toml"  # in [service]: the shards' feature set (a built-in
                                    # name or TOML; default: a served database's stored set,
                                    # else Table 1)

Shards are numbered in file order; a document lives on shard ``identity.shard_of(doc, n)``
(its content id modulo n), so the list of shards must not be reordered once documents exist.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap_retrieval.indexer.rpc import Limits, Tls, Transport

__all__ = ["MAX_WORKERS", "ServiceConfig", "ShardConfig", "check_workers", "load_config"]


@dataclass(frozen=True)
class ShardConfig:
    """One shard: a remote ``address``, or a local database ``path`` served by a child process
    (or, with ``in_process_shards``, in the service's own process).

    A remote shard is reached over TLS when ``tls_ca`` (a PEM CA) is given; local shards
    listen on loopback and speak plaintext.
    """

    name: str
    address: str | None = None
    path: Path | None = None
    tls_ca: Path | None = None
    tls_server_name: str | None = None


@dataclass
class ServiceConfig:
    """Everything the query service needs to run."""

    shards: list[ShardConfig]
    listen: str = "127.0.0.1:0"
    roots: list[Path] = field(default_factory=list)
    shard_timeout_s: float = 5.0
    missing_shards: str = "partial"
    shard_token: str | None = None
    tokens: dict[str, str] = field(default_factory=dict)
    limits: Limits = field(default_factory=Limits)
    tls: Tls | None = None
    #: the shards' feature set as the config names it (built-in name or TOML path)
    feature_set: str | None = None
    #: keepalive, idle/age limits, stream bounds, default timeout (`rpc.Transport`)
    transport: Transport = field(default_factory=Transport)
    #: serve the local shards in the service's process (threads), not as child processes
    in_process_shards: bool = False
    #: processes sharing the port (`_replicas`); more than 1 implies `in_process_shards`
    workers: int = 1
    #: local shards build their template columns as they start (`_warmup.prepare_learned`)
    learned_columns_at_start: bool = True

    @property
    def shards_in_process(self) -> bool:
        """Whether the local shards are opened in the service's process(es): asked for
        (`in_process_shards`), or implied by several `workers`."""
        return self.in_process_shards or self.workers > 1


def load_config(path: str | Path,
                default_shards: Sequence[ShardConfig] = ()) -> ServiceConfig:  # fmt: skip
    """Read and validate a service config file.

    `default_shards` are served when the file lists no ``[[shards]]`` (``mocap serve DB``:
    the database's own folders, so a config of tokens and limits alone serves DB); without
    them such a file is refused.

    Raises
    ------
    ValueError
        Naming the file and what to fix.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    try:
        return config_from_mapping(data, path.parent, default_shards)
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def config_from_mapping(data: Mapping[str, Any], base: Path,
                        default_shards: Sequence[ShardConfig] = ()) -> ServiceConfig:  # fmt: skip
    """A `ServiceConfig` from parsed TOML; relative paths are relative to `base`;
    `default_shards` when it lists none (`load_config`)."""
    unknown = set(data) - {"service", "tokens", "limits", "tls", "shards"}
    if unknown:
        raise ValueError(f"unknown tables {sorted(unknown)}")
    svc = dict(data.get("service", {}))
    shards = []
    for k, item in enumerate(data.get("shards", [])):
        name = str(item.get("name", f"shard-{k}"))
        extra = set(item) - {"name", "address", "path", "tls_ca", "tls_server_name"}
        if extra:
            raise ValueError(f"shard {name!r}: unknown keys {sorted(extra)}")
        if ("address" in item) == ("path" in item):
            raise ValueError(f"shard {name!r}: give exactly one of 'address' or 'path'")
        if "path" in item and ("tls_ca" in item or "tls_server_name" in item):
            raise ValueError(f"shard {name!r}: TLS is for remote shards ('address'); a local "
                             "shard listens on loopback")  # fmt: skip
        if "tls_server_name" in item and "tls_ca" not in item:
            raise ValueError(f"shard {name!r}: tls_server_name needs tls_ca")
        p = Path(item["path"]) if "path" in item else None
        ca = base / item["tls_ca"] if "tls_ca" in item else None
        if ca is not None and not ca.is_file():
            raise ValueError(f"shard {name!r}: tls_ca {ca} is not a file")
        shards.append(ShardConfig(
            name=name, address=item.get("address"), path=base / p if p else None, tls_ca=ca,
            tls_server_name=item.get("tls_server_name"),
        ))  # fmt: skip
    if not shards:
        shards = list(default_shards)
    if not shards:
        raise ValueError("no [[shards]] configured")
    if len({s.name for s in shards}) != len(shards):
        raise ValueError("shard names must be unique")
    policy = str(svc.pop("missing_shards", "partial"))
    if policy not in ("partial", "fail"):
        raise ValueError(f"service.missing_shards must be 'partial' or 'fail', got {policy!r}")
    limits = dict(data.get("limits", {}))
    transport = Transport.from_tables(svc, limits)
    for key in Transport.__dataclass_fields__:
        svc.pop(key, None)
        limits.pop(key, None)
    timeout = svc.pop("shard_timeout_s", 5.0)
    if not isinstance(timeout, (int, float)) or not math.isfinite(timeout) or timeout <= 0:
        raise ValueError(f"service.shard_timeout_s must be a finite number of seconds > 0, "
                         f"got {timeout!r}")  # fmt: skip
    in_process = _pop_flag(svc, "in_process_shards", False)
    workers = svc.pop("workers", 1)
    check_workers(workers, "service.workers")
    learned_at_start = _pop_flag(svc, "learned_columns_at_start", True)
    tls = None
    if "tls" in data:
        t = data["tls"]
        ca = t.get("client_ca")
        tls = Tls(cert=base / t["cert"], key=base / t["key"], client_ca=base / ca if ca else None)
    cfg = ServiceConfig(
        shards=shards,
        listen=str(svc.pop("listen", "127.0.0.1:0")),
        roots=[base / Path(r) for r in svc.pop("roots", [])],
        shard_timeout_s=float(timeout),
        missing_shards=policy,
        shard_token=svc.pop("shard_token", None),
        tokens={str(k): str(v) for k, v in data.get("tokens", {}).items()},
        limits=Limits.from_mapping(limits),
        transport=transport,
        tls=tls,
        feature_set=_feature_set_name(svc.pop("feature_set", None), base),
        in_process_shards=in_process,
        workers=workers,
        learned_columns_at_start=learned_at_start,
    )
    if svc:
        raise ValueError(f"unknown [service] keys {sorted(svc)}")
    return cfg


def _pop_flag(svc: dict[str, Any], key: str, default: bool) -> bool:
    """``[service]`` key `key` as a boolean (`default` when absent), else `ValueError`."""
    value = svc.pop(key, default)
    if not isinstance(value, bool):
        raise ValueError(f"service.{key} must be true or false, got {value!r}")
    return value


def _feature_set_name(value: Any, base: Path) -> str | None:
    if value is None:
        return None
    text = str(value)
    return str(base / text) if text.endswith(".toml") else text


#: Most processes one service may run on a port.
MAX_WORKERS = 64


def check_workers(value: Any, what: str) -> None:
    """`value` as a count of service processes, else `ValueError` naming `what`."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_WORKERS:
        raise ValueError(f"{what} must be a whole number of processes from 1 to {MAX_WORKERS}, "
                         f"got {value!r}")  # fmt: skip
