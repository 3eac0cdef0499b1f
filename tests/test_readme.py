"""Every command in README.md's fenced ``sh`` blocks runs as written from the repo root.

The commands are taken from the README itself, nothing substituted, and run in order (so
``mocap index DB`` precedes ``mocap query DB``) with the working directory a temporary copy of
the repo root (links to its folders), so the ``DB`` folders and pictures they write vanish
with it. ``mocap`` is this environment's (its ``bin`` folder first on ``PATH``). Skipped, each
for the reason listed in `SKIPPED`: the setup commands that create virtual environments, and
the commands that need a running server or a display.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: command prefix -> why the test does not run it
SKIPPED = {
    "python3 -m venv": "creates a virtual environment and installs packages (CI's setup step)",
    "mocap serve": "serves until stopped (the service tests start it: tests/service)",
    "mocap query --server": "needs the running server that 'mocap serve' starts",
    "mocap view plugins/sample_data/cmu/13_29.amc --db": "opens a window: needs a display",
}


def readme_commands() -> list[str]:
    """The shell commands of README's ``sh`` blocks, in order, comments stripped."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    commands = []
    for block in re.findall(r"^```sh\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL):
        for line in block.splitlines():
            command = line.split("  #", 1)[0].strip()
            if command and not command.startswith("#"):
                commands.append(command)
    return commands


def _skipped(command: str) -> bool:
    return any(command.startswith(prefix) for prefix in SKIPPED)


def test_the_readme_has_the_commands_this_test_expects() -> None:
    commands = readme_commands()
    ran = [c for c in commands if not _skipped(c)]
    assert sum(c.startswith("python3 -m venv") for c in commands) == 2
    assert all(any(c.startswith(p) for c in commands) for p in SKIPPED), "a stale skip"
    assert ran.index("mocap index DB plugins/sample_data/cmu/") < ran.index(
        "mocap query DB examples/query.json --json"
    )
    assert (REPO / "examples/query.json").is_file()


@pytest.mark.slow
def test_every_readme_command_runs_from_the_repo_root(tmp_path: Path) -> None:
    root = tmp_path / "repo"
    root.mkdir()
    for entry in REPO.iterdir():
        if entry.name not in (".venv", ".git") and not entry.name.startswith("DB"):
            (root / entry.name).symlink_to(entry)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    env.pop("MOCAP_VERBOSE", None)
    for command in readme_commands():
        if _skipped(command):
            continue
        r = subprocess.run(shlex.split(command), cwd=root, env=env, capture_output=True,
                           text=True, timeout=600)  # fmt: skip
        assert r.returncode == 0, f"{command!r} failed ({r.returncode}): {r.stderr[-2000:]}"
        if command.startswith("mocap view"):
            assert (root / "out.png").stat().st_size > 0
            # the renderer's start-up log stays off stderr without --verbose
            noise = [ln for ln in r.stderr.splitlines()
                     if re.search(r"XDG_RUNTIME_DIR|FEngine|EGL", ln)]  # fmt: skip
            assert noise == [], noise
    assert (root / "DB/database.json").is_file() and (root / "DB4/database.json").is_file()
