"""The project's docs cannot drift from the code: the service TOML of ``docs/service.md``
loads, every ``mocap`` sub-command is in ``docs/cli.md``, every SPEC key the parser accepts
is in ``docs/spec.md``, and ``--help`` is plain text (no reST markup)."""

from __future__ import annotations

import argparse
import ast
import re
from pathlib import Path

import pytest
from mocap_retrieval.plugins.cli import build_parser
from mocap_retrieval.query_service.config import load_config

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def _fenced(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def test_the_service_toml_of_the_docs_loads_with_every_setting(tmp_path: Path) -> None:
    (block,) = _fenced((DOCS / "service.md").read_text(encoding="utf-8"), "toml")
    config = tmp_path / "service.toml"
    config.write_text(block, encoding="utf-8")
    (tmp_path / "tls").mkdir()
    (tmp_path / "tls/shards-ca.pem").write_text("a CA", encoding="utf-8")  # checked at load
    cfg = load_config(config)
    assert cfg.listen == "127.0.0.1:50051" and cfg.missing_shards == "partial"
    assert cfg.roots == [tmp_path / "../data/mocap"] and cfg.shard_token == "internal-s3cret"
    assert sorted(cfg.tokens.values()) == ["admin", "read", "write"]
    assert cfg.tls is not None and cfg.tls.client_ca == tmp_path / "tls/clients-ca.pem"
    local, remote = cfg.shards
    assert local.path == tmp_path / "db/shard-0" and local.address is None
    assert remote.address == "10.0.0.5:50061" and remote.tls_server_name == "shard1.lan"
    # the documented defaults are the code's
    from mocap_retrieval.indexer.rpc import Limits

    assert cfg.limits == Limits()
    doc = (DOCS / "service.md").read_text(encoding="utf-8")
    for name in Limits.__dataclass_fields__:
        assert f"`limits.{name}` | `{getattr(Limits(), name)}`" in doc, name


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    out: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out[name] = sub
    return out


def test_every_mocap_command_is_in_docs_cli() -> None:
    commands = _subcommands(build_parser())
    assert {"inspect", "index", "query", "serve", "view"} <= set(commands)
    doc = (DOCS / "cli.md").read_text(encoding="utf-8")
    missing = [c for c in commands if not re.search(rf"^## `mocap {c}\b", doc, re.MULTILINE)]
    assert missing == []


def _all_parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    found, todo = [], [("mocap", build_parser())]
    while todo:
        name, p = todo.pop()
        found.append((name, p))
        todo += [(f"{name} {n}", s) for n, s in _subcommands(p).items()]
    return found


@pytest.mark.parametrize("name, parser", _all_parsers(), ids=lambda v: str(v))
def test_help_is_plain_text(name: str, parser: argparse.ArgumentParser) -> None:
    text = parser.format_help()
    assert "``" not in text, f"{name} --help shows reST markup"
    assert not re.search(r"(?<![`\w])`[^`\s][^`]*`(?![`\w])", text), f"{name} --help: `x`"


def test_query_help_says_what_a_spec_is() -> None:
    text = _subcommands(build_parser())["query"].format_help()
    for word in ("example", "rank", "limit", "collapse", "max_cost", "docs/spec.md", "merge"):
        assert word in text


def test_serve_help_names_the_keys_serve_json_prints() -> None:
    # the keys of `mocap serve --json` (docs/cli.md): {"address", "shards", "workers"}
    text = " ".join(_subcommands(build_parser())["serve"].format_help().split())
    assert '{"address", "shards", "workers"}' in text


def _spec_keys() -> set[str]:
    """Every key `parse_spec` accepts: its key tables and the sets passed to `check_keys`."""
    from mocap_retrieval.indexer import spec

    keys: set[str] = set(spec.SPEC_KEYS) | set(spec.LEAF_KEYS) | set(spec.EXAMPLE_KEYS)
    tree = ast.parse(Path(spec.__file__).read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "check_keys":
            allowed = node.args[1]
            if not isinstance(allowed, ast.Name):  # a table is counted above
                keys |= {c.value for c in ast.walk(allowed) if isinstance(c, ast.Constant)}
    return {k for k in keys if isinstance(k, str)}


def test_every_spec_key_is_in_docs_spec() -> None:
    keys = _spec_keys()
    assert {"collapse", "max_cost", "skeleton", "mask_cells", "theta", "intersect"} <= keys
    doc = (DOCS / "spec.md").read_text(encoding="utf-8")
    assert [k for k in sorted(keys) if f"`{k}`" not in doc and f'"{k}"' not in doc] == []


def test_every_proto_message_field_and_rpc_has_a_comment() -> None:
    declaration = re.compile(
        r"(message|enum|rpc|service) \w+|(optional |repeated )?[\w.]+ \w+ = \d+;|[A-Z_0-9]+ = \d+;"
    )
    bare = []
    for proto in sorted((REPO / "proto").rglob("*.proto")):
        if "third_party" in proto.parts:  # upstream copies (health, google.rpc), as published
            continue
        lines = proto.read_text(encoding="utf-8").splitlines()
        for i, line in enumerate(lines):
            if declaration.match(line.strip()) and not lines[i - 1].strip().startswith("//"):
                bare.append(f"{proto.relative_to(REPO)}:{i + 1}: {line.strip()}")
    assert bare == []
