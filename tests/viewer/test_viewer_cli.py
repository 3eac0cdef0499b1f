"""``mocap view --server``: the connection flags reach the service client."""

from __future__ import annotations

import argparse

import pytest


def _parse(*argv: str) -> argparse.Namespace:
    from mocap_retrieval.viewer import cli

    root = argparse.ArgumentParser()
    cli.register(root.add_subparsers())
    return root.parse_args(["view", *argv])


def test_connection_flags_reach_the_service_backend() -> None:
    from mocap_retrieval.viewer import cli
    from mocap_retrieval.viewer._backend import ServiceBackend, make_backend

    args = _parse("--server", "127.0.0.1:1", "--token", "t0k", "--tls-ca", "ca.pem",
                  "--tls-client-cert", "me.pem", "--tls-client-key", "me.key")  # fmt: skip
    backend = make_backend(server=args.server, connection=cli._connection(args))
    assert isinstance(backend, ServiceBackend)
    assert backend.connection == {"token": "t0k", "tls_ca": "ca.pem", "tls_cert": "me.pem",
                                  "tls_key": "me.key"}  # fmt: skip
    plain = make_backend(server="127.0.0.1:1", connection=cli._connection(_parse("--server", "x")))
    assert isinstance(plain, ServiceBackend) and plain.connection == {}


def test_a_half_client_certificate_is_refused_by_name() -> None:
    from mocap_retrieval.viewer._backend import BackendError, ServiceBackend

    backend = ServiceBackend("127.0.0.1:1", connection={"tls_ca": "ca.pem", "tls_cert": "me.pem"})
    with pytest.raises(BackendError, match="both its chain and its key"):
        backend.run_query({"example": {"doc": 0}, "query": {"index": "lower",
                                                             "features": ["F5"]}})  # fmt: skip
