"""The format-plugin contract, checked on every discovered reader (a sweep, like sklearn's).

Parametrised over `plugins.FORMATS.names()`, so a newly installed plugin (a third party's as
well: `test_third_party_format` runs this file with one installed) is held to the same rules:

* it declares ``name`` (the entry-point name), lower-case dotted ``extensions`` and
  ``api_version == API_VERSION``;
* ``probe`` answers False on random bytes and on an empty file, and never raises;
* ``read`` of random bytes or of an empty file raises `MotionFormatError`, nothing else;
* ``read`` with an unknown keyword option raises `TypeError`;
* on real sample files (skipped without the shared data) a reader claims its own format's
  sample and no other's, and reads its own into a valid `Motion`.

A reader that does not import yet is skipped with its load error.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap_retrieval import plugins
from mocap_retrieval.plugins import API_VERSION, CANONICAL_JOINTS, FormatReader, MotionFormatError
from mocap_retrieval.plugins.sketches import EXAMPLES_DIR

NAMES = plugins.FORMATS.names()
SEED = 20060410  # random "files" are fixed, so a failure reproduces

#: One real sample per built-in format: (folder under the shared data or "sketches", file).
SAMPLES = {
    "asfamc": ("shared", "cmu_asfamc/subjects/01/01_01.amc"),
    "bvh": ("shared", "cmu_bvh/fairmotion/01_01.bvh"),
    "c3d": ("shared", "cmu_c3d/85_02.c3d"),
    "sketch": ("sketches", "jumping_jack.toml"),
}


def load(name: str) -> Any:
    try:
        return plugins.FORMATS.load(name)
    except plugins.PluginLoadError as exc:
        pytest.skip(f"format plugin {name!r} is not importable (yet): {exc}")


def random_file(folder: Path, suffix: str, size: int = 4096) -> Path:
    rng = np.random.default_rng(SEED)
    path = folder / f"random{suffix}"
    path.write_bytes(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
    return path


def suffixes(cls: Any) -> list[str]:
    return [*cls.extensions, ".bin"]


@pytest.mark.parametrize("name", NAMES)
def test_declares_the_plugin_api(name: str) -> None:
    cls = load(name)
    assert cls.name == name, "the entry-point name and the reader's name must agree"
    assert cls.api_version == API_VERSION
    assert isinstance(cls.extensions, tuple) and cls.extensions
    for ext in cls.extensions:
        assert isinstance(ext, str) and ext.startswith(".") and ext == ext.lower(), ext
    assert isinstance(cls(), FormatReader)
    assert (cls.__doc__ or "").strip(), "a reader says what it reads in its docstring"


@pytest.mark.parametrize("name", NAMES)
def test_probe_says_no_to_random_bytes_and_empty_files(name: str, tmp_path: Path) -> None:
    reader = load(name)()
    for suffix in suffixes(reader):
        path = random_file(tmp_path, suffix)
        assert reader.probe(path, path.read_bytes()[:4096]) is False, suffix
        empty = tmp_path / f"empty{suffix}"
        empty.write_bytes(b"")
        assert reader.probe(empty, b"") is False, suffix


@pytest.mark.parametrize("name", NAMES)
def test_read_of_garbage_raises_a_format_error(name: str, tmp_path: Path) -> None:
    reader = load(name)()
    for suffix in reader.extensions:
        empty = tmp_path / f"empty{suffix}"
        empty.write_bytes(b"")
        for path in (random_file(tmp_path, suffix), empty):
            with pytest.raises(MotionFormatError) as info:
                reader.read(path)
            message = str(info.value)
            assert str(path) in message, f"the error must name the file: {message}"


@pytest.mark.parametrize("name", NAMES)
def test_unknown_option_is_a_type_error(name: str, tmp_path: Path) -> None:
    reader = load(name)()
    path = random_file(tmp_path, reader.extensions[0])
    with pytest.raises(TypeError):
        reader.read(path, no_such_option=1)


@pytest.mark.parametrize("name", NAMES)
def test_declared_options_are_those_read_takes(name: str) -> None:
    import inspect

    reader = load(name)()
    declared = plugins.api.reader_option_names(reader)
    params = inspect.signature(reader.read).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    assert all(k in params or takes_any for k in declared), (name, declared)
    assert all(isinstance(v, str) for v in declared.values())


class _CatchAllReader:
    """A reader as the plugin API used to document it: ``read(path, **options)``."""

    name = "catchall"
    extensions = (".catchall",)
    api_version = API_VERSION

    def read(self, path: Path, **options: Any) -> Any:
        raise AssertionError("the host must refuse the option before reading")


def test_an_option_a_reader_does_not_declare_is_one_line_naming_it() -> None:
    from mocap_retrieval.plugins import ReaderOptionError, check_reader_options

    with pytest.raises(ReaderOptionError) as caught:
        check_reader_options(_CatchAllReader(), {"skeleton": "x.asf"}, flag="--")
    assert str(caught.value) == (
        "--skeleton does not apply to catchall files: the catchall reader takes no "
        "'skeleton' option (its options: none)"
    )
    sketch = load("sketch")()
    with pytest.raises(ReaderOptionError, match=r"\(its options: fps\)"):
        check_reader_options(sketch, {"mapping": "cmu"})
    declared = type("Declared", (_CatchAllReader,), {"options": {"skeleton": "its ASF"}})()
    check_reader_options(declared, {"skeleton": "x.asf"})  # declared: accepted


def test_inspect_with_an_option_the_reader_does_not_take_is_a_clean_error(capsys: Any) -> None:
    from mocap_retrieval.plugins.cli import main

    sketch = EXAMPLES_DIR / "jumping_jack.toml"
    assert main(["inspect", str(sketch), "--skeleton", "x.asf", "--json"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    assert "the sketch reader takes no 'skeleton' option (its options: --fps)" in err[0]


# --------------------------------------------------------------------------------------
# Real samples (the shared data; the sketch sample ships with the package)
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def samples(request: pytest.FixtureRequest) -> dict[str, Path]:
    """Format name -> a real sample file of that format (shared-data ones when present)."""
    out = {}
    for fmt, (where, rel) in SAMPLES.items():
        if where == "sketches":
            out[fmt] = EXAMPLES_DIR / rel
            continue
        try:
            root = request.getfixturevalue("shared_data")
        except pytest.skip.Exception:
            continue
        if (root / rel).is_file():
            out[fmt] = root / rel
    return out


@pytest.mark.parametrize("name", NAMES)
def test_probe_claims_its_own_sample_and_no_other(name: str, samples: dict[str, Path]) -> None:
    reader = load(name)()
    if name in SAMPLES and name not in samples:
        pytest.skip(f"no sample for {name!r}: the shared data is absent")
    for fmt, path in samples.items():
        with path.open("rb") as fh:
            head = fh.read(4096)
        claims = reader.probe(path, head)
        assert claims is (fmt == name), f"{name}.probe({path.name}) = {claims}"


@pytest.mark.parametrize("name", NAMES)
def test_reads_its_sample_into_a_valid_motion(name: str, samples: dict[str, Path]) -> None:
    reader = load(name)()
    if name not in samples:
        pytest.skip(f"no real sample of {name!r} here")
    path = samples[name]
    motion = reader.read(path)
    assert motion.source["format"] == name
    assert Path(motion.source["path"]) == path
    assert motion.n_frames > 10 and math.isfinite(motion.fps) and motion.fps > 0
    assert set(motion.joint_names) <= set(CANONICAL_JOINTS)
    assert motion.positions.dtype == np.float32
    assert np.isfinite(motion.positions).mean() > 0.9
    # metres, y-up: a person is between 1 and 2.5 m tall, the head above the feet
    if motion.has_joints(["headtop", "lankle"]):
        p = np.nanmedian(motion.positions, axis=0)
        height = p[motion.joint_index("headtop"), 1] - p[motion.joint_index("lankle"), 1]
        assert 1.0 < height < 2.5, height
    if math.isfinite(motion.hl):
        assert 0.2 < motion.hl < 0.4, motion.hl
    # the registry picks the same reader for the file
    assert plugins.find_reader(path).name == name


class _RuntimeReaderA:
    """A reader registered at run time by the registry tests below."""

    name = "contract_runtime"
    extensions = (".contractrt",)
    api_version = API_VERSION

    def probe(self, path: Path, head: bytes) -> bool:
        return False

    def read(self, path: Path) -> Any:
        raise MotionFormatError(path, "never reads")


class _RuntimeReaderB(_RuntimeReaderA):
    """The replacement registered over `_RuntimeReaderA` with clobber=True."""


class _CrashingProbeReader(_RuntimeReaderA):
    """A reader whose probe breaks the contract by raising."""

    name = "contract_crash"
    extensions = (".contractcrash",)

    def probe(self, path: Path, head: bytes) -> bool:
        raise RuntimeError("probe exploded")


@pytest.fixture
def fresh_formats() -> Any:
    """The global FORMATS registry, rediscovered afterwards (runtime registrations dropped)."""
    yield plugins.FORMATS
    plugins.FORMATS.reset()


def test_clobber_and_reset_drop_the_cached_reader_instance(fresh_formats: Any) -> None:
    fresh_formats.register("contract_runtime", f"{__name__}:_RuntimeReaderA")
    first = plugins.get_reader("contract_runtime")
    assert type(first) is _RuntimeReaderA
    assert plugins.get_reader("contract_runtime") is first  # one instance while unchanged
    fresh_formats.register("contract_runtime", f"{__name__}:_RuntimeReaderB", clobber=True)
    assert type(plugins.get_reader("contract_runtime")) is _RuntimeReaderB
    sketch = plugins.get_reader("sketch")
    fresh_formats.reset()
    assert plugins.get_reader("sketch") is not sketch
    assert "contract_runtime" not in fresh_formats.names()


def test_a_crashing_probe_is_recorded_as_the_plugin_error(
    fresh_formats: Any, tmp_path: Path
) -> None:
    fresh_formats.register("contract_crash", f"{__name__}:_CrashingProbeReader")
    path = random_file(tmp_path, ".contractcrash")
    with pytest.raises(plugins.UnsupportedFormatError):
        plugins.find_reader(path)  # no other reader takes random bytes; the crash is not raised
    errors = {info.name: info.error for info in fresh_formats.list()}
    assert errors["contract_crash"] is not None
    assert "probe" in errors["contract_crash"] and "probe exploded" in errors["contract_crash"]
    assert all(errors[n] is None for n in NAMES if n in errors and n != "contract_crash")
    with pytest.raises(plugins.PluginLoadError, match="probe exploded"):
        plugins.get_reader("contract_crash")


def test_an_empty_time_range_is_told_in_rounded_seconds() -> None:
    # Motion.slice_seconds words an empty range as the engine's one rule does (to the ms)
    take = Path(plugins.__file__).resolve().parent / "sample_data" / "cmu" / "13_29.amc"
    motion = plugins.read_motion(take)
    with pytest.raises(ValueError) as err:
        motion.slice_seconds(10 / 120, 10 / 120)
    assert str(err.value) == (
        "time range 0.083..0.083 s holds no frame of a 38.267 s motion (frames 0:4592)"
    )
    assert motion.slice_seconds(None, 10.5 / 120).n_frames == 11


def test_a_time_range_cuts_the_same_frames_everywhere() -> None:
    """`Motion.slice_seconds`, the engine's `frame_range` and a ``--range As:Bs`` take the
    frames of `seconds_to_frames`, the one rule (a frame starts at k / fps, inside
    [start, end); a float a hair past a frame's start counts as it)."""
    from mocap_retrieval.indexer.engine import frame_range, parse_range

    take = Path(plugins.__file__).resolve().parent / "sample_data" / "cmu" / "13_29.amc"
    motion = plugins.read_motion(take)
    n, fps = motion.n_frames, motion.fps
    assert plugins.seconds_to_frames(n, 120.0, 1.5, 4.0) == (180, 480)
    assert plugins.seconds_to_frames(n, 120.0, 0.1 + 0.2, None) == (36, n)  # 36.00000000000001
    assert plugins.seconds_to_frames(n, 120.0, 10.4 / 120, 10.6 / 120) == (11, 11)
    for lo, hi in [(0.0, 1.0), (0.1 + 0.2, 2.05), (1.0 / 3.0, 7.0 / 3.0), (None, 0.5), (3.0, None)]:
        a, b = plugins.seconds_to_frames(n, fps, lo, hi)
        cut = motion.slice_seconds(lo, hi)
        assert cut.n_frames == b - a and np.array_equal(cut.positions, motion.positions[a:b])
        assert frame_range(n, fps, lo, hi) == (a, b)
        text = f"{'' if lo is None else f'{lo!r}s'}:{'' if hi is None else f'{hi!r}s'}"
        assert parse_range(text, n, fps) == (a, b), text
