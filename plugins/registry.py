"""Plugin discovery: entry-point groups read once, targets imported on first use.

Three groups exist, each a `Registry`:

* ``mocap_retrieval.formats``: format readers (`plugins.api.FormatReader` classes);
* ``mocap_retrieval.feature_types``: feature types (`plugins.api.FeatureType` classes);
* ``mocap_retrieval.commands``: ``mocap`` sub-commands (a ``register(subparsers)`` callable).

Built-in plugins are declared in ``pyproject.toml`` exactly as a third party's would be, so
discovery is always exercised. Discovery stores the ``module:attr`` strings and imports
nothing; a plugin that fails to import, or is of an incompatible API version, is recorded
with its error (see `Registry.list`) and never takes the host down; so is a format plugin
whose ``probe`` raises (the contract says it never does): it is then reported broken and
skipped. Two plugins of the same name: a warning, and the first in sorted (distribution,
value) order wins, deterministically. `Registry.instance` keeps one instance per plugin;
`Registry.register` and `Registry.reset` drop the instances of what they replace.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from .api import API_VERSION, FormatReader, Motion, UnsupportedFormatError, check_reader_options

__all__ = [
    "COMMANDS",
    "FEATURE_TYPES",
    "FORMATS",
    "PluginInfo",
    "PluginLoadError",
    "Registry",
    "find_reader",
    "read_motion",
]


class PluginLoadError(ImportError):
    """A plugin could not be imported, or does not fit the plugin API."""


@dataclass(frozen=True)
class PluginInfo:
    """One discovered plugin: its name, ``module:attr`` target, distribution and load error."""

    name: str
    value: str
    distribution: str
    error: str | None = None


class Registry:
    """The plugins of one entry-point group, by name.

    Parameters
    ----------
    group : str
        The entry-point group.
    check : callable, optional
        Called with each loaded object; raises `PluginLoadError` when it does not fit.
    """

    def __init__(self, group: str, check: Any = None) -> None:
        self.group = group
        self._check = check
        self._targets: dict[str, PluginInfo] | None = None
        self._loaded: dict[str, Any] = {}
        self._instances: dict[str, Any] = {}
        self._errors: dict[str, str] = {}

    # -- discovery -----------------------------------------------------------------------
    def _discover(self) -> dict[str, PluginInfo]:
        if self._targets is None:
            found: dict[str, PluginInfo] = {}
            eps = sorted(
                metadata.entry_points(group=self.group),
                key=lambda ep: (ep.name, _dist_name(ep), ep.value),
            )
            for ep in eps:
                info = PluginInfo(ep.name, ep.value, _dist_name(ep))
                if ep.name in found and found[ep.name].value != ep.value:
                    warnings.warn(
                        f"{self.group}: two plugins named {ep.name!r} "
                        f"({found[ep.name].value} from {found[ep.name].distribution} and "
                        f"{ep.value} from {info.distribution}); using the first",
                        RuntimeWarning,
                        stacklevel=3,
                    )
                    continue
                found[ep.name] = info
            self._targets = found
        return self._targets

    def register(self, name: str, value: str, *, clobber: bool = False) -> None:
        """Register ``module:attr`` under `name` at run time (tests, notebooks).

        A plugin replaced with `clobber` is forgotten entirely: its loaded object, its
        instance (`instance`) and its recorded error.

        Raises
        ------
        ValueError
            When `name` is taken and `clobber` is False.
        """
        targets = self._discover()
        if name in targets and not clobber:
            raise ValueError(
                f"{self.group}: {name!r} is already registered as {targets[name].value}; "
                "pass clobber=True to replace it"
            )
        targets[name] = PluginInfo(name, value, "<runtime>")
        self._loaded.pop(name, None)
        self._instances.pop(name, None)
        self._errors.pop(name, None)

    def names(self) -> list[str]:
        """Names of all discovered plugins, loadable or not, sorted."""
        return sorted(self._discover())

    # -- loading -------------------------------------------------------------------------
    def load(self, name: str) -> Any:
        """The plugin object (class or callable) registered as `name`, imported once.

        Raises
        ------
        KeyError
            When no plugin has that name (the message lists those that do).
        PluginLoadError
            When the plugin cannot be imported or does not fit the API.
        """
        if name in self._loaded:
            return self._loaded[name]
        targets = self._discover()
        if name not in targets:
            raise KeyError(
                f"no {self.group} plugin named {name!r}; installed: "
                f"{', '.join(sorted(targets)) or 'none'}"
            )
        if name in self._errors:
            raise PluginLoadError(self._errors[name])
        info = targets[name]
        try:
            obj = _import_target(info.value)
            if self._check is not None:
                self._check(obj)
        except Exception as exc:  # a broken plugin is recorded, never fatal
            message = (
                f"{self.group} plugin {name!r} ({info.value} from {info.distribution}) "
                f"failed to load: {type(exc).__name__}: {exc}"
            )
            self._errors[name] = message
            raise PluginLoadError(message) from exc
        self._loaded[name] = obj
        return obj

    def instance(self, name: str) -> Any:
        """The plugin registered as `name` (a class), instantiated once; errors as `load`."""
        if name not in self._instances:
            self._instances[name] = self.load(name)()
        return self._instances[name]

    def record_error(self, name: str, problem: str) -> None:
        """Mark plugin `name` broken by `problem` (``"crashed ..."``): `list` reports it and
        `load` raises it from now on, as for a plugin that failed to load."""
        info = self._discover()[name]
        self._errors[name] = (
            f"{self.group} plugin {name!r} ({info.value} from {info.distribution}) {problem}"
        )
        self._loaded.pop(name, None)
        self._instances.pop(name, None)

    def list(self) -> list[PluginInfo]:
        """Every discovered plugin, each loaded once to report its error (None when fine)."""
        out = []
        for name, info in sorted(self._discover().items()):
            try:
                self.load(name)
                out.append(info)
            except PluginLoadError as exc:
                out.append(PluginInfo(info.name, info.value, info.distribution, str(exc)))
        return out

    def items(self) -> Iterator[tuple[str, Any]]:
        """(name, object) for each plugin that loads; broken ones are skipped."""
        for name in self.names():
            try:
                yield name, self.load(name)
            except PluginLoadError:
                continue

    def reset(self) -> None:
        """Forget discovery, loaded objects and instances (after installing a package at run
        time)."""
        self._targets = None
        self._loaded.clear()
        self._instances.clear()
        self._errors.clear()


def _dist_name(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return dist.name if dist is not None else "?"


def _import_target(value: str) -> Any:
    module_name, _, attr = value.partition(":")
    obj: Any = importlib.import_module(module_name.strip())
    for part in attr.strip().split(".") if attr.strip() else []:
        obj = getattr(obj, part)
    return obj


def _check_api_version(obj: Any) -> None:
    version = getattr(obj, "api_version", None)
    if version != API_VERSION:
        hint = (
            ": import the plugin API from mocap_retrieval.plugins (it was 'plugins' in API 1) "
            f"and declare api_version = {API_VERSION} (README, 'Moving a plugin to API 2')"
            if version == 1
            else ""
        )
        raise PluginLoadError(
            f"{obj!r} declares api_version={version!r}; this host speaks {API_VERSION}{hint}"
        )


def _check_format(obj: Any) -> None:
    _check_api_version(obj)
    for attr in ("name", "extensions", "probe", "read"):
        if not hasattr(obj, attr):
            raise PluginLoadError(f"format plugin {obj!r} lacks {attr!r}")


def _check_feature_type(obj: Any) -> None:
    _check_api_version(obj)
    for attr in ("name", "n_joints", "unit", "comparison", "quantity"):
        if not hasattr(obj, attr):
            raise PluginLoadError(f"feature-type plugin {obj!r} lacks {attr!r}")
    if obj.comparison not in (">", "<"):
        raise PluginLoadError(f"{obj!r}: comparison must be '>' or '<', not {obj.comparison!r}")


FORMATS = Registry("mocap_retrieval.formats", _check_format)
FEATURE_TYPES = Registry("mocap_retrieval.feature_types", _check_feature_type)
COMMANDS = Registry("mocap_retrieval.commands")


def get_reader(name: str) -> FormatReader:
    """The instance of the format reader registered as `name` (`Registry.instance`)."""
    return FORMATS.instance(name)  # type: ignore[no-any-return]


def find_reader(path: str | Path, *, format: str | None = None) -> FormatReader:
    """The reader for `path`: `format` if given, else by extension, then by probing.

    Readers whose extensions match are tried first, in name order, and the first whose
    `probe` accepts the file's first bytes wins; then every other reader is probed. A probe
    that raises is recorded as the plugin's error (`Registry.record_error`) and the search
    goes on without that reader. When no probe accepts the file but a plugin claims its
    extension as its own (not one of its `generic_extensions`), that plugin's reader is
    returned: the file is a broken file of its format, and its ``read`` says what is wrong.

    Raises
    ------
    UnsupportedFormatError
        When no installed reader accepts the file and no plugin owns its extension.
    FileNotFoundError
        When `path` does not exist.
    """
    path = Path(path)
    if format is not None:
        try:
            return get_reader(format)
        except KeyError as exc:
            raise UnsupportedFormatError(path, str(exc.args[0])) from None
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with path.open("rb") as fh:
        head = fh.read(4096)
    suffix = path.suffix.lower()
    by_ext: list[str] = []
    others: list[str] = []
    owner: str | None = None  # the first plugin whose own (not generic) extension this is
    for name, cls in FORMATS.items():
        (by_ext if suffix in tuple(cls.extensions) else others).append(name)
        if suffix in tuple(cls.extensions) and owner is None:
            if suffix not in tuple(getattr(cls, "generic_extensions", ())):
                owner = name
    crashed: set[str] = set()
    for name in by_ext + others:
        reader = get_reader(name)
        try:
            accepted = reader.probe(path, head)
        except Exception as exc:  # a probe must never decide by crashing
            FORMATS.record_error(name, f"crashed probing {path}: {type(exc).__name__}: {exc}")
            crashed.add(name)
            continue
        if accepted:
            return reader
    if owner is not None and owner not in crashed:
        return get_reader(owner)  # a corrupt file of this format: its reader explains
    known = sorted({e for _, cls in FORMATS.items() for e in cls.extensions})
    raise UnsupportedFormatError(
        path,
        f"no installed format plugin reads this file (extension {suffix or 'none'!r}; "
        f"supported: {', '.join(known)}); see 'mocap formats'",
    )


def read_motion(path: str | Path, *, format: str | None = None, **options: Any) -> Motion:
    """Read any supported motion file into a `Motion`.

    Parameters
    ----------
    path : str or Path
        The file.
    format : str, optional
        A format plugin's name; by default it is chosen by extension and probing.
    **options
        Passed to the reader (``skeleton=`` for AMC, ``mapping=`` for BVH/C3D, ...).

    Returns
    -------
    Motion

    Raises
    ------
    MotionFormatError
        The file is malformed, truncated or unsupported; the message names file and problem.
    ReaderOptionError
        An option the reader does not take (`FormatReader` ``options``).
    """
    reader = find_reader(path, format=format)
    check_reader_options(reader, options)
    return reader.read(Path(path), **options)
