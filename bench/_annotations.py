"""Ground truth for the quality benchmark: annotated intervals of the real files, and relevance.

Contract
--------
`load_intervals` reads ``annotations/ALL_SEGMENTS_120hz.csv`` (1-based inclusive 120 Hz frames)
and returns `Interval` records with **0-based, end-exclusive** frames, the convention of hits
(``cli.md``). Rows without a harmonized label are kept under their raw label (they never match
a query class, but document what a stretch is). Trial-level labels of ``D20_like_proposal.csv``
("soccer - kick ball", "jump", "forward jump", ...) become whole-file intervals of kind
``"trial"`` for the classes ``kick`` and ``jump``: the whole take is that motion, with some
lead-in and rest, so a hit anywhere in it counts as relevant.

`unjudged_intervals` does the same for the large database's distractor files (CMU trials
outside D20), from B. Hahne's CMU index (``cmu_index/``): a trial whose description names a
query class ("walk", "run/jog", "forward jump", "Start Hop Stop", ...) gets a whole-file
interval of that class marked ``ignore``. Nobody marked where in the take the motion is, so
hits in it are *unjudged*: neither relevant nor counted (the conservative choice: counting
them false would charge the system for true instances, counting them relevant would credit
hits on the take's lead-in).

`score` applies the relevance rule of the benchmark: a hit is relevant when it overlaps an
interval whose label is one of the query's relevant labels; a ground-truth interval of the
query's primary labels is *found* when some hit overlaps it, each counted at most once; hits
that overlap only ``ignore`` intervals (mirrored copies of asymmetric classes, see
``bench_quality``) count neither as relevant nor as hits.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = [
    "D20File",
    "Interval",
    "Score",
    "cmu_descriptions",
    "d20_files",
    "load_intervals",
    "rename",
    "score",
    "unjudged_intervals",
]

_ALL = "annotations/ALL_SEGMENTS_120hz.csv"
_D20 = "annotations/D20_like_proposal.csv"
#: 14_14 and 14_20 have no 14.asf; 13.asf has the same bones and DOFs (data README).
_STAND_IN_ASF = "cmu_asfamc/subjects/13/13.asf"
#: Trial descriptions of D20_like_proposal.csv that label a whole take with a query class.
_TRIAL_CLASSES = (("kick", "kick"), ("jump", "jump"))
_CMU_INDEX = "cmu_index/cmu-mocap-index-spreadsheet.csv"
#: Words of a CMU trial description and the class they name (`unjudged_intervals`).
_UNJUDGED_WORDS = (
    ("jump", "jump"),
    ("hop", "hop_both_legs"),
    ("walk", "walk"),
    ("run", "jog"),
    ("jog", "jog"),
    ("kick", "kick"),
    ("punch", "punch"),
    ("box", "punch"),
)


@dataclass(frozen=True)
class Interval:
    """One annotated stretch of one file.

    Parameters
    ----------
    path : str
        The motion file, relative to the data folder (or a derived document's name).
    label : str
        Harmonized label (``"jumping_jack"``), else the source's raw label.
    start, end : int
        Frames, 0-based, end exclusive.
    source : str
        ``mocap6_hughes``, ``hdm05_cut``, ``cmu86_kruger``, ``leitmotifs`` or ``trial``.
    ignore : bool
        Hits overlapping it are neither relevant nor counted (mirrored asymmetric classes).
    """

    path: str
    label: str
    start: int
    end: int
    source: str
    ignore: bool = False


@dataclass(frozen=True)
class D20File:
    """One AMC file of the D20-like database and the ASF it is read with."""

    path: str
    skeleton: str
    frames: int
    stand_in_skeleton: bool


def d20_files(data: Path) -> list[D20File]:
    """The AMC files of ``annotations/D20_like_proposal.csv`` (148,050 frames).

    14_14 and 14_20 lack 14.asf and are read with 13.asf (same DOFs, other bone lengths).
    """
    out = []
    with open(data / _D20, newline="") as fh:
        for row in csv.DictReader(fh):
            skel = row["skeleton"]
            stand_in = not skel.endswith(".asf")
            out.append(D20File(row["file"], _STAND_IN_ASF if stand_in else skel,
                               int(row["frames"]), stand_in))  # fmt: skip
    return out


def load_intervals(data: Path, files: Iterable[str] | None = None) -> list[Interval]:
    """All annotated intervals, restricted to `files` (relative paths) when given."""
    keep = None if files is None else set(files)
    out = []
    with open(data / _ALL, newline="") as fh:
        for row in csv.DictReader(fh):
            if keep is not None and row["motion_file"] not in keep:
                continue
            out.append(Interval(row["motion_file"], row["harmonized"] or row["label"],
                                int(row["start_frame"]) - 1, int(row["end_frame"]),
                                row["source"]))  # fmt: skip
    with open(data / _D20, newline="") as fh:
        for row in csv.DictReader(fh):
            if not row["role"].startswith("trial-level") or (keep and row["file"] not in keep):
                continue
            desc = row["description"].lower()
            for word, label in _TRIAL_CLASSES:
                if word in desc:
                    out.append(Interval(row["file"], label, 0, int(row["frames"]), "trial"))
    return out


def cmu_descriptions(data: Path) -> dict[str, str]:
    """CMU trial id (``"02_04"``) -> its description in the CMU index."""
    out = {}
    with open(data / _CMU_INDEX, newline="", encoding="utf-8", errors="replace") as fh:
        for row in csv.reader(fh):
            if len(row) >= 3 and row[0] == "CMU_mocap" and "_" in row[1]:
                out[row[1].strip()] = row[2].strip()
    return out


def unjudged_intervals(path: str, n_frames: int, descriptions: dict[str, str]) -> list[Interval]:
    """Whole-file ``ignore`` intervals for the classes a CMU trial's description names.

    Parameters
    ----------
    path : str
        The file, relative to the data folder; its stem is the trial id (``02_04.bvh``).
    n_frames : int
        The file's frames.
    descriptions : dict of str to str
        From `cmu_descriptions`.
    """
    desc = descriptions.get(Path(path).stem, "").lower()
    labels = sorted({label for word, label in _UNJUDGED_WORDS if word in desc})
    return [Interval(path, lab, 0, n_frames, "cmu_index", ignore=True) for lab in labels]


def rename(
    intervals: Iterable[Interval],
    path: str,
    *,
    scale: float = 1.0,
    n_frames: int | None = None,
    ignore_labels: Iterable[str] = (),
) -> list[Interval]:
    """Intervals of a derived copy: new document name, frames scaled (time warp), some ignored."""
    ign = set(ignore_labels)
    out = []
    for iv in intervals:
        a, b = round(iv.start * scale), round(iv.end * scale)
        if n_frames is not None:
            a, b = min(a, n_frames - 1), min(max(b, a + 1), n_frames)
        out.append(replace(iv, path=path, start=a, end=max(b, a + 1),
                           ignore=iv.ignore or iv.label in ign))  # fmt: skip
    return out


@dataclass(frozen=True)
class Score:
    """Relevance of one hit list against the ground truth.

    Parameters
    ----------
    n_gt : int
        Ground-truth intervals of the primary labels.
    found : int
        Of them, overlapped by at least one hit.
    n_hits : int
        Hits counted (those overlapping only ignored intervals are left out).
    relevant : numpy.ndarray, shape=(n_hits_given,), bool
        Per given hit, in the given order: relevant.
    counted : numpy.ndarray, shape=(n_hits_given,), bool
        Per given hit: counted (not ignored).
    """

    n_gt: int
    found: int
    n_hits: int
    relevant: np.ndarray
    counted: np.ndarray

    @property
    def n_relevant(self) -> int:
        """Relevant hits."""
        return int(self.relevant.sum())

    def top(self, k: int) -> int:
        """Relevant hits among the first `k` counted hits (in the given order)."""
        return int(self.relevant[self.counted][:k].sum())


def score(hits: Sequence[tuple[str, int, int]], intervals: Sequence[Interval],
          primary: Iterable[str], relevant: Iterable[str] = ()) -> Score:  # fmt: skip
    """Score hits ``(path, start, end)`` (frames, end exclusive) against `intervals`.

    Parameters
    ----------
    hits : sequence of (str, int, int)
    intervals : sequence of Interval
    primary : iterable of str
        Labels whose intervals make the recall denominator (and are relevant).
    relevant : iterable of str
        Further labels whose overlap makes a hit relevant (not counted in recall).
    """
    prim = set(primary)
    rel = prim | set(relevant)
    by_path: dict[str, list[Interval]] = defaultdict(list)
    for iv in intervals:
        if iv.label in rel:
            by_path[iv.path].append(iv)
    gt = [iv for iv in intervals if iv.label in prim and not iv.ignore]
    found: set[Interval] = set()
    is_rel = np.zeros(len(hits), dtype=bool)
    counted = np.ones(len(hits), dtype=bool)
    for i, (path, s, e) in enumerate(hits):
        over = [iv for iv in by_path.get(path, ()) if s < iv.end and iv.start < e]
        real = [iv for iv in over if not iv.ignore]
        if real:
            is_rel[i] = True
            found.update(iv for iv in real if iv.label in prim)
        elif over:
            counted[i] = False
    return Score(len(gt), len(found), int(counted.sum()), is_rel, counted)
