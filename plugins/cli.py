"""The ``mocap`` command: a dispatcher whose sub-commands come from entry points.

Each package of the system contributes its sub-commands through the entry-point group
``mocap_retrieval.commands`` (a ``register(subparsers)`` callable), so this lowest layer never
imports the layers above it, and a package that is not installed (the viewer on a server host)
simply contributes none. Conventions every command follows (``../shared/spec/cli.md``):
``--json`` prints one JSON document on stdout and nothing else; progress and logs go to
stderr; a failure exits non-zero with one line on stderr, never a traceback. With ``--json``
that line is one JSON object, ``{"error": {"reason", "message", "metadata"}}``: a domain error's
own (``MocapError.to_json``, the same embedded and through ``--server``), ``BAD_MOTION_FILE``
for a file a reader refuses, else ``MALFORMED_REQUEST``.

Exit statuses: 0 success; 1 the command failed as a whole; 2 a usage error (argparse);
`EXIT_PARTIAL` (3) the command ran but some of its items failed (``mocap index`` with files
under ``failed``: the summary still lists them); 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from ._malloc import freed_memory_environ, keep_freed_memory
from ._threads import limit_blas_threads, usable_cores
from .registry import COMMANDS, PluginLoadError

__all__ = [
    "EXIT_PARTIAL",
    "CommandError",
    "check_output",
    "emit",
    "freed_memory_environ",
    "keep_freed_memory",
    "limit_blas_threads",
    "main",
    "plain_help",
    "usable_cores",
    "writing_output",
]

EXIT_PARTIAL = 3
"""Exit status of a command that ran but some of whose items (files) failed."""


class CommandError(Exception):
    """A failure to report as one line on stderr (exit status `code`)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def check_output(path: Path, flag: str) -> None:
    """Refuse an output file that cannot be written, before a command does its work.

    A missing folder on `path` is no reason (`writing_output` makes it); the nearest existing
    one must be a writable folder, and `path` itself, when present, a writable file.

    Raises
    ------
    CommandError
        Naming `flag`, `path` and why.
    """
    if path.is_dir():
        raise CommandError(f"{flag} {path}: cannot write it: it is a folder")
    if path.exists():
        if not os.access(path, os.W_OK):
            raise CommandError(f"{flag} {path}: cannot write it: permission denied")
        return
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise CommandError(f"{flag} {path}: cannot write it: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CommandError(f"{flag} {path}: cannot write it: {folder} is not writable")


@contextlib.contextmanager
def writing_output(path: Path, flag: str) -> Iterator[Path]:
    """Write the output file `path` inside the block, the folders missing on its path made
    first; an `OSError` doing either is a `CommandError` naming `flag`, `path` and the reason
    (what `check_output` could not foresee: a full disk, a race)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield path
    except OSError as exc:
        raise CommandError(f"{flag} {path}: cannot write it: {exc.strerror or exc}") from None


def emit(args: argparse.Namespace, payload: Any, text: str | None = None) -> None:
    """Print `payload` as JSON when ``--json`` was given, else `text` (or the JSON, indented)."""
    if getattr(args, "json", False):
        json.dump(payload, sys.stdout, allow_nan=False, default=_json_default)
        sys.stdout.write("\n")
    else:
        if text is None:
            text = json.dumps(payload, indent=2, default=_json_default)
        sys.stdout.write(text.rstrip("\n") + "\n")
    sys.stdout.flush()


_LITERAL = re.compile(r"``([^`]+)``")
_ROLE = re.compile(r"(?<![`\w])`([^`]+)`(?![`\w])")


def plain_help(doc: str) -> str:
    """A module docstring as plain text for ``--help`` (commands use it as their description).

    Docstrings are written in reST for the API docs; ``--help`` shows text as is, so literal
    markup (double backticks), role markup (single backticks) and a literal-block ``::`` at a
    line's end are reduced to plain text. Everything else (line breaks, indentation) is kept.
    """
    text = _LITERAL.sub(r"\1", doc)
    text = _ROLE.sub(r"\1", text)
    return re.sub(r"(?<=\S)::$", ":", text, flags=re.MULTILINE)


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if hasattr(obj, "__fspath__"):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def build_parser() -> argparse.ArgumentParser:
    """The full parser, with every installed package's sub-commands."""
    parser = argparse.ArgumentParser(
        prog="mocap",
        description="Content-based retrieval of motion capture data (query by example).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS.names():
        try:
            COMMANDS.load(name)(sub)
        except Exception as exc:
            # one broken command package must not take the others down; say so on request
            if os.environ.get("MOCAP_DEBUG"):
                print(f"mocap: note: commands of {name!r} unavailable: {exc}", file=sys.stderr)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mocap``; returns the exit status."""
    limit_blas_threads()
    parser = build_parser()
    args = parser.parse_args(argv)
    # a warning (e.g. the engine's ClampWarning) is one line naming the command, not a
    # "file:line: Category" dump
    warnings.formatwarning = lambda message, *_a, **_k: (
        f"mocap {args.command}: warning: {message}\n"
    )
    try:
        status = args.func(args)
    except KeyboardInterrupt:
        print("mocap: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (``mocap ... | head``): not an error of ours, stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        error = _error_json(exc)
        if error is None:
            raise
        if getattr(args, "json", False):
            print(json.dumps(error, default=str), file=sys.stderr)
        else:
            print(f"mocap {args.command}: error: {error['error']['message']}", file=sys.stderr)
        return exc.code if isinstance(exc, CommandError) else 1
    return int(status or 0)


def _error_json(exc: BaseException) -> dict[str, Any] | None:
    """The error line of a user error (module docstring); None for a bug (a traceback)."""
    to_json = getattr(exc, "to_json", None)
    if callable(to_json) and isinstance(getattr(exc, "reason", None), str):
        return dict(to_json())  # a MocapError (indexer.errors; not imported by this layer)
    from .api import MotionFormatError

    if isinstance(exc, MotionFormatError):
        reason = "BAD_MOTION_FILE"
    elif isinstance(exc, CommandError | ValueError | KeyError | OSError | PluginLoadError):
        reason = "MALFORMED_REQUEST"
    else:
        return None
    message = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    return {"error": {"reason": reason, "message": message, "metadata": {}}}


if __name__ == "__main__":  # pragma: no cover
    # run the package's copy of this module, so exceptions raised by commands (which import
    # plugins.cli) are the same classes main() catches
    from mocap_retrieval.plugins.cli import main as _main

    sys.exit(_main())
