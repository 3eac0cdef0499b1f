"""Example keyframe sketches (``*.toml``, ``*.json``) for `plugins.sketch`; format in README.md.

`example_path` finds one by name, so demos and tests need not know where the package lives.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["EXAMPLES_DIR", "example_names", "example_path"]

#: The folder holding the example sketches.
EXAMPLES_DIR = Path(__file__).resolve().parent


def example_names() -> list[str]:
    """Names of the bundled example sketches (file names without suffix), sorted."""
    return sorted(p.stem for p in EXAMPLES_DIR.iterdir() if p.suffix in (".toml", ".json"))


def example_path(name: str) -> Path:
    """The file of the example sketch `name` (``"jumping_jack"`` or ``"jumping_jack.toml"``).

    Raises
    ------
    FileNotFoundError
        When no bundled example has that name (the message lists those that do).
    """
    for candidate in (
        EXAMPLES_DIR / name,
        EXAMPLES_DIR / f"{name}.toml",
        EXAMPLES_DIR / f"{name}.json",
    ):
        if candidate.is_file() and candidate.suffix in (".toml", ".json"):
            return candidate
    raise FileNotFoundError(f"no example sketch {name!r}; bundled: {', '.join(example_names())}")
