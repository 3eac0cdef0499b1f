"""Cutting a clip of repeated motion into its cycles (one repetition each), to learn from.

Contract
--------
* `cycle_period(bits, fps)` is a clip's repetition period in frames, or None when the clip
  is not periodic. Over the clip's template columns (`templates.feature_columns` at
  `rate_hz`), the self-distance at lag k is ``d(k) = mean |x[t + k] - x[t]|`` (all features,
  all columns t that have a partner), for k from `MIN_CYCLE_S` to half the clip (two cycles
  at least) or `MAX_CYCLE_S`, the shorter (the work grows with the lags: an hour's take
  costs as many lags as a minute's). The period is the first local minimum of d within
  `NEAR_BEST` of its least value (so not a multiple of the period), and the clip is periodic
  when that minimum is at most `PERIODIC` times d's median (a clip unlike itself at every
  lag is one motion).
* `split_cycles(clip)` cuts a periodic clip into its whole cycles from its first frame, and
  drops the partial cycle at its end; a clip that is not periodic comes back whole, alone.
  A cycle is named ``NAME#k`` (k from 1). With ``like`` (a cycle of the same motion), the
  cycles start at the offset within the first period whose columns are nearest ``like``'s
  stretched to the period (mean absolute difference), when two whole cycles still follow
  it: at ``like``'s phase.
* `class_cycles(clips)` cuts each of a class's examples: the first periodic one from its
  first frame, the others like its first cycle. It returns each example's pieces.
* `cut_class(clips, groups)` is what learning takes (``--cycles``): the pieces in one list,
  each in its example's group (`groups`, e.g. performers, else the example's own name, so
  that τ is chosen on distances to other examples' cycles); the clips and groups as given
  when nothing was cut.

Why: a motion template is one performance of a motion aligned against others (Müller &
Röder's training clips hold one repetition each); an annotated stretch of a long take often
holds several (the CMU sample's 13_29: four jumping jacks, two squats), and a template of
the whole stretch matches only a stretch with as many repetitions. Learned from 13_29's six
stretches whole, the queries found one of the four classes 13_30 shares with it; cut into
cycles, all four (``tests/test_learn_examples_cli.py``). Why the phase: a template averages
its examples after aligning them by DTW from their first column, which cannot undo cycles
that start at different points of the motion. In ``mocap bench takes`` (mocap6's CMU
takes, one left out), cycles cut like the class's first one found 62 % of the annotated
stretches, at frame precision 0.60 and recall 0.50; each stretch cut from its first frame,
58 %, 0.60 and 0.48; the stretches whole, 42 %, 0.54 and 0.40. Why `PERIODIC` 0.6: at 0.7
or 0.85 more stretches were cut and found (70 % / 66 %), but fewer frames labelled right
(recall 0.44 / 0.43, precision 0.48 / 0.48); `NEAR_BEST` 1.05 or 1.3 changed nothing there.

Units: frames of the clip (0-based); seconds for `MIN_CYCLE_S`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "MAX_CYCLE_S",
    "MIN_CYCLE_S",
    "NEAR_BEST",
    "PERIODIC",
    "class_cycles",
    "cut_class",
    "cycle_period",
    "split_cycles",
]

#: The shortest and the longest cycle looked for, seconds.
MIN_CYCLE_S = 0.5
MAX_CYCLE_S = 10.0
#: A local minimum of the self-distance within this factor of the least is the period.
NEAR_BEST = 1.15
#: A clip is periodic when its period's self-distance is at most this share of the median.
PERIODIC = 0.6


def cycle_period(bits: np.ndarray, fps: float, rate_hz: float | None = None) -> int | None:
    """The repetition period of a clip's feature `bits` (n_frames, n_features), in frames,
    or None when it is not periodic (module docstring); `rate_hz` defaults to
    `templates.DEFAULT_RATE_HZ`, the rate templates learn at."""
    return _period(*_columns(bits, fps, rate_hz), fps)


def split_cycles(clip: Any, rate_hz: float | None = None, like: Any = None) -> list[Any]:
    """`clip` (a `templates.Clip`) cut into its whole cycles, or ``[clip]`` when it is not
    periodic; with `like` (a `templates.Clip` of one cycle), at its phase (module docstring)."""
    from .templates import Clip

    x, block = _columns(clip.bits, clip.fps, rate_hz)
    period = _period(x, block, clip.fps)
    n = len(clip.bits)
    if period is None or n // period < 2:
        return [clip]
    start = 0 if like is None else _phase(x, block, period, like, rate_hz)
    if (n - start) // period < 2:
        start = 0
    return [Clip(clip.bits[start + k * period : start + (k + 1) * period], clip.fps,
                 f"{clip.name}#{k + 1}") for k in range((n - start) // period)]  # fmt: skip


def _columns(bits: np.ndarray, fps: float, rate_hz: float | None) -> tuple[np.ndarray, int]:
    """`templates.feature_columns` at `rate_hz`, default the templates' rate."""
    from .templates import DEFAULT_RATE_HZ, feature_columns

    return feature_columns(np.asarray(bits), float(fps), rate_hz or DEFAULT_RATE_HZ)


def _period(x: np.ndarray, block: int, fps: float) -> int | None:
    """`cycle_period` of a clip's columns `x` (`block` frames each, at `fps`)."""
    n = len(x)
    lo = max(1, int(np.ceil(MIN_CYCLE_S * fps / block)))
    hi = min(n // 2, int(MAX_CYCLE_S * fps / block))
    if hi - lo < 2:  # too short for two cycles and a minimum between lags
        return None
    lags = np.arange(lo, hi + 1)
    d = np.array([np.abs(x[k:] - x[:-k]).mean() for k in lags])
    median = float(np.median(d))
    inner = np.flatnonzero((d[1:-1] <= d[:-2]) & (d[1:-1] <= d[2:])) + 1
    near = inner[d[inner] <= NEAR_BEST * d.min()]
    if not len(near) or median <= 0.0:
        return None
    k = int(near[0])
    if d[k] > PERIODIC * median:
        return None
    return int(lags[k]) * block


def class_cycles(clips: Sequence[Any], rate_hz: float | None = None) -> list[list[Any]]:
    """Each of a class's example `clips` cut by `split_cycles`, the first periodic one from
    its first frame and the others like that one's first cycle; one list of pieces a clip."""
    out: list[list[Any]] = []
    like = None
    for clip in clips:
        parts = split_cycles(clip, rate_hz, like)
        if like is None and len(parts) > 1:
            like = parts[0]
        out.append(parts)
    return out


def cut_class(clips: Sequence[Any], groups: Sequence[str] | None = None,
              rate_hz: float | None = None) -> tuple[list[Any], list[str] | None]:  # fmt: skip
    """A class's example `clips` as `class_cycles` cuts them, in one list, and each piece's
    group: its example's in `groups`, else the example's name (module docstring)."""
    parts = class_cycles(clips, rate_hz)
    if all(len(p) == 1 for p in parts):
        return list(clips), None if groups is None else list(groups)
    own = list(groups) if groups is not None else [c.name for c in clips]
    return ([c for p in parts for c in p],
            [g for p, g in zip(parts, own, strict=True) for _ in p])  # fmt: skip


def _phase(x: np.ndarray, block: int, period: int, like: Any, rate_hz: float | None) -> int:
    """The first frame (a multiple of `block`) at which a clip's columns `x` over one
    `period` are nearest `like`'s, stretched to the period."""
    ref = _columns(like.bits, like.fps, rate_hz)[0]
    m = max(1, period // block)
    # `like` stretched to m columns (linear between its columns)
    t = np.linspace(0.0, len(ref) - 1.0, m)
    i = np.floor(t).astype(np.int64)
    j = np.minimum(i + 1, len(ref) - 1)
    w = (t - i)[:, None]
    r = ref[i] * (1.0 - w) + ref[j] * w
    offsets = [o for o in range(m) if o + m <= len(x)]
    if not offsets:
        return 0
    best = min(offsets, key=lambda o: (float(np.abs(x[o : o + m] - r).mean()), o))
    return best * block
