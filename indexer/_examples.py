"""Examples to feature bits, by the one frame-range rule of the system.

Contract
--------
* `example_bits` turns any example (`PathExample`, `DocExample`, `SketchExample`,
  `PosesExample`, `BitsExample`) into the feature values of every feature of a feature set
  over its frames, cut by `frame_range`; `parse_range` is the same rule for the command
  line's ``A:B`` text. A range past the clip is clamped to it with a `ClampWarning`,
  everywhere; an empty one is an `EmptyExampleError` (a `SpecError` on the command line).
* `resolve_examples` replaces every example of a SPEC by its bits, each distinct example
  once; within `wanting_quantities` the examples' real-valued quantities come too.

The query engine (`engine`) re-exports these names: a shard only ever sees `BitsExample`.
Units: seconds and frames (0-based, end exclusive).
"""

from __future__ import annotations

import contextlib
import contextvars
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from mocap_retrieval.plugins import seconds_to_frames

from .errors import EmptyExampleError, ExampleTooLongError, FeatureSetMismatchError, SpecError
from .feature_set import FeatureSet
from .spec import (
    BitsExample,
    DocExample,
    Example,
    PathExample,
    PosesExample,
    QuerySpec,
    SketchExample,
)

__all__ = [
    "ClampWarning",
    "DocumentBits",
    "example_bits",
    "frame_range",
    "parse_range",
    "quantities_wanted",
    "resolve_examples",
    "wanting_quantities",
]


class DocumentBits(Protocol):
    """Where `DocExample` bits come from (a `Database` or a `Shard`)."""

    def bits(self, doc: str) -> np.ndarray: ...

    def document(self, doc: str) -> Any: ...


class ClampWarning(UserWarning):
    """A range reached past the clip's ends and was clamped to them (the `mocap` dispatcher
    prints it as one ``warning:`` line on stderr)."""


def _clamp(a: int, b: int, n_frames: int, fps: float, asked: str) -> tuple[int, int]:
    """``[a, b)`` clamped to ``[0, n_frames)``, warning once when that changed it."""
    ca, cb = max(a, 0), min(b, n_frames)
    if (ca, cb) != (a, b) and cb > ca:
        warnings.warn(
            f"the range {asked} reaches past the clip (frames 0:{n_frames}, "
            f"{n_frames / fps if fps > 0 else 0.0:.3f} s): clamped to frames {ca}:{cb}",
            ClampWarning,
            stacklevel=3,
        )
    return ca, cb


def frame_range(
    n_frames: int, fps: float, start_s: float | None, end_s: float | None
) -> tuple[int, int]:
    """Frames ``[a, b)`` of an example cut: the one rule of the system.

    Frame k starts at k/fps; the range holds the frames starting at or after `start_s` and
    before `end_s` (either end open when None), seconds. A range past the clip's ends is
    clamped to them, with a `ClampWarning`.

    Raises
    ------
    EmptyExampleError
        When the range holds no frame.
    """
    a, b = seconds_to_frames(n_frames, fps, start_s, end_s)
    asked = f"{_seconds(start_s, 'start')}..{_seconds(end_s, 'end')} s (frames {a}:{b})"
    ca, cb = _clamp(a, b, n_frames, fps, asked)
    if cb <= ca:
        length = n_frames / fps if fps > 0 else 0.0
        raise EmptyExampleError(
            f"the example range {asked} holds no frame of a {length:.3f} s motion "
            f"(frames 0:{n_frames})",
            start_s=start_s,
            end_s=end_s,
        )
    return ca, cb


def _seconds(t: float | None, open_end: str) -> str:
    """A range end for a message: seconds to the millisecond (a frame at 120 Hz lasts 8.3 ms),
    `open_end` when there is none."""
    return open_end if t is None else f"{t:.3f}"


def parse_range(
    text: str | None, n_frames: int, fps: float, what: str = "--range"
) -> tuple[int, int]:
    """Frames ``[a, b)`` of a command line's range `text`, by the rule of `frame_range`.

    `text` is ``A:B`` in 0-based frames, B exclusive (``120:480``), or in seconds with an
    ``s`` suffix (``1.5s:4s``); either side may be empty (``:300``, ``120:``); None is the
    whole clip. A range past the clip's ends is clamped, with a `ClampWarning`.

    Raises
    ------
    SpecError
        When `text` does not parse or the range holds no frame (the message names `what`,
        the option, and the accepted forms).
    """
    if not text:
        return 0, n_frames
    a_text, sep, b_text = text.partition(":")
    if not sep:
        raise SpecError(f"{what} {text!r}: give A:B in frames (120:480) or seconds (1.5s:4s)")

    def one(part: str, default: int) -> int:
        part = part.strip()
        if not part:
            return default
        try:
            if part.endswith("s"):
                return seconds_to_frames(0, fps, float(part[:-1]), None)[0]
            return int(part)
        except ValueError:
            raise SpecError(
                f"{what} {text!r}: {part!r} is neither a frame number nor seconds like 1.5s"
            ) from None

    a, b = one(a_text, 0), one(b_text, n_frames)
    ca, cb = _clamp(a, b, n_frames, fps, f"{what} {text}")
    if cb <= ca:
        span = f"{a / fps:.3f}..{b / fps:.3f} s, " if fps > 0 else ""
        raise SpecError(f"{what} {text!r} ({span}frames {a}:{b}) holds no frame of this "
                        f"{n_frames}-frame motion")  # fmt: skip
    return ca, cb


def example_bits(
    example: Example,
    feature_set: FeatureSet,
    *,
    documents: DocumentBits | None = None,
    read: Callable[[PathExample | SketchExample], Any] | None = None,
    max_frames: int | None = None,
) -> BitsExample:
    """The feature values of every feature of `feature_set` over an example's frames.

    Parameters
    ----------
    example : Example
    feature_set : FeatureSet
    documents : DocumentBits, optional
        Needed for a `DocExample`.
    read : callable, optional
        Reads a path or sketch example into a `Motion` (the service confines paths to its
        roots); default `mocap_retrieval.plugins.read_motion`.
    max_frames : int, optional
        Longest example allowed, frames (after the cut).

    Returns
    -------
    BitsExample
        Without a range: its bits are the example's frames.

    Raises
    ------
    EmptyExampleError, ExampleTooLongError, FeatureSetMismatchError, DocumentNotFoundError,
    MotionFormatError, OSError
    """
    if isinstance(example, BitsExample):
        if example.digest != feature_set.digest or tuple(example.feature_ids) != tuple(
            feature_set.all_ids
        ):
            raise FeatureSetMismatchError(
                "the example's features come from another feature set than this database's "
                f"({feature_set.name!r}, digest {feature_set.digest[:12]}...)",
                digest=example.digest[:64],
            )
        bits, fps = np.asarray(example.bits, dtype=bool), float(example.fps)
        quantities = example.quantities
    elif isinstance(example, DocExample):
        if documents is None:
            raise SpecError("a 'doc' example needs a database to take the document from")
        fps = float(documents.document(example.doc).fps)
        bits = documents.bits(example.doc)
        quantities = _doc_quantities(documents, example.doc, feature_set)
    else:
        motion = _motion(example, read)
        fps = float(motion.fps)
        if motion.n_frames == 0:
            raise EmptyExampleError("the example motion has no frames")
        from .features import evaluate_features

        bits = np.asarray(evaluate_features(motion, feature_set.features), dtype=bool)
        quantities = None
        # poses travel whole and the query service caches their bits: always evaluated, so
        # a cached example serves every cost (query_spec_to_proto sends them only if needed)
        if _WANT_QUANTITIES.get() or isinstance(example, PosesExample):
            from .ranking_costs import motion_quantities

            quantities = motion_quantities(motion, feature_set)
    a, b = frame_range(bits.shape[0], fps, example.start_s, example.end_s)
    if max_frames is not None and b - a > max_frames:
        raise ExampleTooLongError(
            f"the example has {b - a} frames; at most {max_frames} are allowed (cut it with "
            "start_s/end_s)",
            frames=b - a,
            max_example_frames=max_frames,
        )
    q = None if quantities is None else quantities[a:b]
    return BitsExample(bits[a:b], fps, tuple(feature_set.all_ids), feature_set.digest,
                       quantities=q)  # fmt: skip


#: Set while `resolve_examples` resolves the examples of a SPEC ranked by the quantities
#: cost: only then does `example_bits` evaluate the quantities (a second pass over the poses).
_WANT_QUANTITIES: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "want_quantities", default=False
)


@contextlib.contextmanager
def wanting_quantities(want: bool = True) -> Iterator[None]:
    """Within it, `example_bits` also gives the examples' real-valued quantities (the
    quantities cost reads them), or (`want` False) does not.

    `resolve_examples` sets it for a SPEC ranked by quantities; a shard uses it when the
    query service asks for a stored document's quantities (``GetExampleFeatures``).
    """
    token = _WANT_QUANTITIES.set(want)
    try:
        yield
    finally:
        _WANT_QUANTITIES.reset(token)


def quantities_wanted() -> bool:
    """Whether the examples resolved now need their quantities (see `wanting_quantities`)."""
    return _WANT_QUANTITIES.get()


def _doc_quantities(documents: Any, doc: str, feature_set: FeatureSet) -> np.ndarray | None:
    """A stored document's quantities from its stored poses, when wanted and stored (None
    otherwise: the shard says so if it ranks by quantities)."""
    if not (_WANT_QUANTITIES.get() and hasattr(documents, "positions")):
        return None
    from .ranking_costs import document_quantities

    return document_quantities(documents, documents.document(doc))


def _motion(example: Example, read: Callable[[Any], Any] | None) -> Any:
    from mocap_retrieval.plugins import Motion, read_motion

    if isinstance(example, PosesExample):
        if not (example.fps > 0 and example.hl > 0):
            raise SpecError("example poses need fps > 0 and hl > 0", field="example.poses")
        return Motion(positions=example.positions, joint_names=tuple(example.joint_names),
                      fps=example.fps, hl=example.hl)  # fmt: skip
    if read is not None:
        return read(example)
    if isinstance(example, SketchExample):
        return read_motion(Path(example.sketch))
    assert isinstance(example, PathExample)
    options = {"skeleton": example.skeleton} if example.skeleton else {}
    return read_motion(Path(example.path), **options)


def resolve_examples(qs: QuerySpec, resolve: Callable[[Example], BitsExample]) -> QuerySpec:
    """`qs` with every example replaced by its bits, each distinct example resolved once."""
    done: list[tuple[Example, BitsExample]] = []
    with wanting_quantities(qs.rank and qs.cost == "quantities"):
        return _resolve_examples(qs, resolve, done)


def _resolve_examples(qs: QuerySpec, resolve: Callable[[Example], BitsExample],
                      done: list[tuple[Example, BitsExample]]) -> QuerySpec:  # fmt: skip

    def once(ex: Example) -> BitsExample:
        for seen, bits in done:
            if seen is ex or seen == ex:
                return bits
        bits = resolve(ex)
        done.append((ex, bits))
        return bits

    return qs.with_examples(once)
