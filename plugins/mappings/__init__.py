"""Built-in joint mappings: BVH name mappings (``bvh_<name>.toml``, read by
`plugins._bvh_mapping`) and C3D marker-set mappings (``c3d_<name>.toml``, read by
`plugins._c3d_mapping`), package data of this folder.

`mapping_hint` is the one wording of "this file maps no canonical joint: here is what to do",
used by the BVH and C3D readers (and so by ``mocap inspect`` / ``mocap index``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

__all__ = ["mapping_hint"]

_HERE = Path(__file__).resolve().parent
_SHOWN = 20


def mapping_hint(kind: str, labels: Sequence[str]) -> str:
    """What to do about a `kind` file (``"c3d"``, ``"bvh"``) no built-in mapping fits.

    Names ``--mapping`` (``mapping=`` in Python), the built-in mapping files of that kind
    and where their format is described, and the first 20 of `labels` (the file's marker
    or joint names), so a user can write a mapping without opening the file elsewhere.
    """
    files = sorted(p.name for p in _HERE.glob(f"{kind}_*.toml"))
    doc = "C3D.md" if kind == "c3d" else "README.md"
    what = "markers" if kind == "c3d" else "joints"
    shown = ", ".join(labels[:_SHOWN]) + (
        f", ... ({len(labels)} in all)" if len(labels) > _SHOWN else ""
    )
    return (
        f"no built-in {kind.upper()} mapping fits its {what} ({shown or 'none'}); pass "
        f"--mapping FILE.toml (mapping= in Python), written like the built-in ones in "
        f"plugins/mappings/ ({', '.join(files)}; format in plugins/mappings/{doc})"
    )
