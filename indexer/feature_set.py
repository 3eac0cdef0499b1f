"""Feature sets as data: which relational features exist, and which of them form each index.

A feature set is a TOML file (the built-in one is ``indexer/feature_sets/table1.toml``, the
22 features of the paper's Table 1; its README explains the format). Loading validates it
completely, so a bad file fails here, naming the file, the feature and what to fix, never
later in a kernel. Index bit positions depend on the set, so every `FeatureSet` carries a
`digest` (sha256 of a canonical JSON of everything that changes a computed bit) that an index
stores and checks. A feature is a `FeatureSpec` (defined in `indexer.features._spec`, beside
the evaluator that reads it, and re-exported here).

Left twins: a feature may declare ``twin = "F2"`` (or ``twin = {id = "F2", name = "..."}``);
the twin swaps every l/r joint name and, for feature types whose orientation is a
pseudo-vector (``plane``, ``nmove``: the normal is a cross product, which mirroring flips),
reorders the joints by the type's ``mirror_order`` so "in front" means the same for both sides.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from mocap_retrieval.plugins.api import CANONICAL_JOINTS, mirror_joint_name

from . import config
from .features._boolean import ExprSyntaxError, parse_expr
from .features._evaluate import get_feature_type
from .features._spec import HOST_OPTIONS, FeatureSpec, off_threshold
from .index import index_size_problem

__all__ = [
    "BUILTIN_FEATURE_SET",
    "HOST_OPTIONS",
    "FeatureSet",
    "FeatureSetError",
    "FeatureSpec",
    "feature_set_from_dict",
    "load_feature_set",
]

#: The built-in feature set: the 22 features of Table 1 with a lower- and an upper-body index.
BUILTIN_FEATURE_SET = Path(__file__).parent / "feature_sets" / "table1.toml"

_ID = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = {"and", "or", "xor", "not"}


class FeatureSetError(ValueError):
    """A feature set definition is invalid; the message names the source and the problem."""


@dataclass(frozen=True)
class FeatureSet:
    """A validated feature set: its features in file order and its indexes.

    Parameters
    ----------
    name : str
    version : int
    features : tuple of FeatureSpec
        All features, in file order (twins right after their originals).
    indexes : mapping of str to tuple of str
        Index name to the ids of its features (at most `indexer.index.MAX_INDEX_FEATURES`).
    digest : str
        sha256 hex of the canonical JSON of the definition.
    source : str
        Where the set came from (a path, or ``"<dict>"``).
    """

    name: str
    version: int
    features: tuple[FeatureSpec, ...]
    indexes: Mapping[str, tuple[str, ...]] = field(hash=False)
    digest: str
    source: str = field(default="<dict>", compare=False)

    def feature(self, id_or_name: str) -> FeatureSpec:
        """The feature with this id or name.

        Raises
        ------
        KeyError
            Naming the set and listing its ids.
        """
        for f in self.features:
            if id_or_name in (f.id, f.name):
                return f
        raise KeyError(
            f"feature set {self.name!r} ({self.source}) has no feature {id_or_name!r}; "
            f"known: {', '.join(f.id + '=' + f.name for f in self.features)}"
        )

    def index_features(self, index: str) -> tuple[FeatureSpec, ...]:
        """The features of `index` in bit order; ``"all"`` gives every feature of the set.

        Raises
        ------
        KeyError
            When the set has no such index.
        """
        if index == "all" and "all" not in self.indexes:
            return self.features
        try:
            ids = self.indexes[index]
        except KeyError:
            raise KeyError(
                f"feature set {self.name!r} has no index {index!r}; indexes: "
                f"{', '.join(self.indexes)} (or 'all' for every feature)"
            ) from None
        return tuple(self.feature(i) for i in ids)

    @property
    def all_ids(self) -> tuple[str, ...]:
        """Ids of all features, in file order."""
        return tuple(f.id for f in self.features)

    def to_dict(self) -> dict[str, Any]:
        """The set as plain data, with twins expanded; `feature_set_from_dict` reads it back."""
        feats = []
        for f in self.features:
            d = f.definition()
            if d["threshold"] is None:
                del d["threshold"]
            if not d["joints"]:
                del d["joints"]
            if not d["options"]:
                del d["options"]
            if f.description:
                d["description"] = f.description
            feats.append(d)
        return {
            "name": self.name,
            "version": self.version,
            "features": feats,
            "indexes": {k: list(v) for k, v in self.indexes.items()},
        }


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------
def load_feature_set(path: str | Path | None = None) -> FeatureSet:
    """Read and validate a feature set TOML file.

    Parameters
    ----------
    path : str or Path, optional
        The file, or the name of a built-in set (``"table1"``, ``"table1_pose"``); None gives
        ``config.MOCAP_DEFAULT_FEATURE_SET`` if set, else the built-in Table 1 set.

    Returns
    -------
    FeatureSet

    Raises
    ------
    FeatureSetError
        When the file does not parse or a definition is invalid.
    FileNotFoundError
        When the file does not exist.
    """
    if path is None:
        path = config.MOCAP_DEFAULT_FEATURE_SET or BUILTIN_FEATURE_SET
    builtin = BUILTIN_FEATURE_SET.parent / f"{path}.toml"
    if not Path(path).is_file() and builtin.is_file():  # a built-in set by name: "table1_pose"
        path = builtin
    p = Path(path).resolve()
    if not p.is_file():
        raise FileNotFoundError(f"{path}: no such feature set file")
    return _load_cached(str(p), p.stat().st_mtime_ns)


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, _mtime_ns: int) -> FeatureSet:
    return _build(_with_base(_read_toml(Path(path)), Path(path), 0), path)


def _read_toml(path: Path) -> Any:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise FeatureSetError(f"{path}: not valid TOML: {exc}") from None


#: All features of a set form one compound code per frame (`indexer.segments.encode`).
_MAX_FEATURES = 32

#: Longest chain of ``extends`` (a longer one is taken for a cycle).
_MAX_EXTENDS = 8


def _with_base(data: Any, path: Path, depth: int) -> Any:
    """`data` with the set it ``extends`` folded in: base features first, indexes merged.

    ``extends`` names a TOML file relative to `path`'s folder, or a built-in set by name
    (``"table1"``); the extending file's name, version and description win, and an index it
    defines replaces the base's index of that name.
    """
    if not isinstance(data, Mapping) or "extends" not in data:
        return data
    base = data["extends"]
    if not isinstance(base, str) or not base:
        raise FeatureSetError(f"{path}: 'extends' must name a feature set file")
    if depth >= _MAX_EXTENDS:
        raise FeatureSetError(f"{path}: 'extends' chains more than {_MAX_EXTENDS} files (a cycle?)")
    name = base if base.endswith(".toml") else base + ".toml"
    candidates = [path.parent / name, BUILTIN_FEATURE_SET.parent / name]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        raise FeatureSetError(
            f"{path}: extends {base!r}, which is neither beside it nor a built-in set"
        )
    base_data = _with_base(_read_toml(found), found, depth + 1)
    if not isinstance(base_data, Mapping):
        raise FeatureSetError(f"{found}: a feature set is a table")
    out = {k: v for k, v in data.items() if k != "extends"}
    out["features"] = [*base_data.get("features", []), *data.get("features", [])]
    out["indexes"] = {**base_data.get("indexes", {}), **data.get("indexes", {})}
    return out


def feature_set_from_dict(data: Mapping[str, Any]) -> FeatureSet:
    """Validate a feature set given as plain data (the TOML file's structure).

    Parameters
    ----------
    data : mapping
        Keys ``name``, ``version``, ``features`` (list of tables) and ``indexes``.

    Returns
    -------
    FeatureSet

    Raises
    ------
    FeatureSetError
    """
    return _build(data, "<dict>")


def _build(data: Mapping[str, Any], source: str) -> FeatureSet:
    def fail(problem: str) -> FeatureSetError:
        return FeatureSetError(f"{source}: {problem}")

    if not isinstance(data, Mapping):
        raise fail("a feature set is a table with name, version, features and indexes")
    unknown = set(data) - {"name", "version", "description", "features", "indexes"}
    if unknown:
        raise fail(f"unknown top-level keys {sorted(unknown)}")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise fail("'name' must be a non-empty string")
    version = data.get("version", 1)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise fail(f"'version' must be a positive integer, got {version!r}")
    raw = data.get("features")
    if not isinstance(raw, Sequence) or isinstance(raw, str) or not raw:
        raise fail("'features' must be a non-empty list of tables ([[features]])")

    specs: list[FeatureSpec] = []
    exprs: dict[str, Any] = {}  # id -> parsed expression, resolved after all leaves exist
    twin_of: dict[str, str] = {}  # original id -> twin id
    for i, item in enumerate(raw):
        where = f"feature #{i + 1}" + (
            f" ({item.get('id')})" if isinstance(item, Mapping) and item.get("id") else ""
        )
        if not isinstance(item, Mapping):
            raise fail(f"{where}: must be a table")
        spec, parsed, twin = _parse_feature(item, lambda p, w=where: fail(f"{w}: {p}"))
        specs.append(spec)
        if parsed is not None:
            exprs[spec.id] = parsed
        if twin is not None:
            tspec, tparsed = _make_twin(spec, parsed, twin, lambda p, w=where: fail(f"{w}: {p}"))
            specs.append(tspec)
            twin_of[spec.id] = tspec.id
            if tparsed is not None:
                exprs[tspec.id] = tparsed

    if len(specs) > _MAX_FEATURES:
        raise fail(
            f"{len(specs)} features (twins included); at most {_MAX_FEATURES} fit the compound "
            "code that ranking compares"
        )
    ids: dict[str, FeatureSpec] = {}
    names: dict[str, FeatureSpec] = {}
    for s in specs:
        if s.id in ids or s.id in names:
            raise fail(f"duplicate feature id {s.id!r}")
        ids[s.id] = s
    for s in specs:
        if s.name in names or (s.name in ids and ids[s.name] is not s):
            raise fail(f"duplicate feature name {s.name!r}")
        names[s.name] = s

    resolved = _resolve_exprs(exprs, twin_of, ids, names, fail)
    specs = [resolved.get(s.id, s) for s in specs]

    indexes_raw = data.get("indexes", {})
    if not isinstance(indexes_raw, Mapping):
        raise fail("'indexes' must be a table of index name = [feature ids]")
    indexes: dict[str, tuple[str, ...]] = {}
    for iname, members in indexes_raw.items():
        if iname == "all":
            raise fail("'all' is reserved (every feature of the set, for ranking)")
        if not isinstance(members, Sequence) or isinstance(members, str) or not members:
            raise fail(f"index {iname!r} must be a non-empty list of feature ids")
        out = []
        for m in members:
            ref = ids.get(m) or names.get(m)
            if ref is None:
                raise fail(f"index {iname!r} names unknown feature {m!r}")
            out.append(ref.id)
        if len(set(out)) != len(out):
            raise fail(f"index {iname!r} lists a feature twice")
        problem = index_size_problem(iname, len(out))
        if problem is not None:
            raise fail(problem)
        indexes[iname] = tuple(out)

    definition = {
        "name": name,
        "version": version,
        "features": [s.definition() for s in specs],
        "indexes": {k: list(v) for k, v in indexes.items()},
    }
    canonical = json.dumps(definition, sort_keys=True, separators=(",", ":"), allow_nan=False)
    digest = hashlib.sha256(canonical.encode()).hexdigest()
    return FeatureSet(
        name=name,
        version=version,
        features=tuple(specs),
        indexes=MappingProxyType(indexes),
        digest=digest,
        source=source,
    )


_FEATURE_KEYS = {"id", "name", "type", "joints", "threshold", "options", "expr", "description",
                 "twin"}  # fmt: skip


def _parse_feature(item: Mapping[str, Any], fail: Any) -> tuple[FeatureSpec, Any, Any]:
    unknown = set(item) - _FEATURE_KEYS
    if unknown:
        raise fail(f"unknown keys {sorted(unknown)}; allowed: {sorted(_FEATURE_KEYS)}")
    fid, fname, ftype = (
        _identifier(item, "id", fail),
        _identifier(item, "name", fail),
        item.get("type"),
    )
    if not isinstance(ftype, str):
        raise fail("'type' must be a feature type name or 'expr'")
    description = item.get("description", "")
    if not isinstance(description, str):
        raise fail("'description' must be a string")
    options = item.get("options", {})
    if not isinstance(options, Mapping):
        raise fail("'options' must be a table")
    options = dict(options)

    if ftype == "expr":
        text = item.get("expr")
        if not isinstance(text, str):
            raise fail("type 'expr' needs an 'expr' string such as \"F1 & !F2\"")
        if item.get("joints") or "threshold" in item or options:
            raise fail("type 'expr' takes no joints, threshold or options")
        try:
            parsed = parse_expr(text)
        except ExprSyntaxError as exc:
            raise fail(str(exc)) from None
        spec = FeatureSpec(fid, fname, "expr", (), math.nan, MappingProxyType({}), text,
                           description)  # fmt: skip
        return spec, parsed, item.get("twin")

    try:
        ft = get_feature_type(ftype)
    except (KeyError, ImportError) as exc:
        raise fail(str(exc.args[0]) if exc.args else str(exc)) from None
    joints = item.get("joints")
    if not isinstance(joints, Sequence) or isinstance(joints, str):
        raise fail("'joints' must be a list of canonical joint names")
    bad = [j for j in joints if j not in CANONICAL_JOINTS]
    if bad:
        raise fail(f"unknown joints {bad}; canonical joints: {', '.join(CANONICAL_JOINTS)}")
    allowed = (ft.n_joints,) if isinstance(ft.n_joints, int) else tuple(ft.n_joints)
    if len(joints) not in allowed:
        raise fail(
            f"type {ftype!r} takes {' or '.join(map(str, allowed))} joints, got {len(joints)}"
        )
    threshold = item.get("threshold")
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)):
        raise fail(f"'threshold' must be a number in {ft.unit}, got {threshold!r}")
    threshold = float(threshold)
    if not math.isfinite(threshold):
        raise fail("'threshold' must be finite")
    _check_options(ft, threshold, options, fail)
    spec = FeatureSpec(fid, fname, ftype, tuple(joints), threshold,
                       MappingProxyType(options), None, description)  # fmt: skip
    return spec, None, item.get("twin")


def _identifier(item: Mapping[str, Any], key: str, fail: Any) -> str:
    value = item.get(key)
    if not isinstance(value, str) or not _ID.match(value) or value.lower() in _RESERVED:
        raise fail(f"{key!r} must be an identifier (letters, digits, _), got {value!r}")
    return value


def _check_options(ft: Any, threshold: float, options: dict[str, Any], fail: Any) -> None:
    type_options = getattr(ft, "options", None)
    if type_options is None:
        # undeclared: the keyword parameters quantity() names (a ** catch-all takes none), so
        # a typo is refused here with the known options instead of a traceback in quantity()
        import inspect

        params = list(inspect.signature(ft.quantity).parameters.values())[3:]
        keyword = (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
        type_options = [p.name for p in params if p.kind in keyword]
    for key, value in options.items():
        if key in HOST_OPTIONS:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise fail(f"option {key!r} must be a number")
            continue
        if type_options is not None and key not in type_options:
            known = sorted(set(type_options) | set(HOST_OPTIONS))
            raise fail(f"type {ft.name!r} has no option {key!r}; options: {known}")
    if "hysteresis_off" in options and "threshold_off" in options:
        raise fail("give hysteresis_off or threshold_off, not both")
    off = off_threshold(ft.comparison, threshold, options)
    if off is not None:
        lenient = off <= threshold if ft.comparison == ">" else off >= threshold
        if not lenient:
            side = "at most" if ft.comparison == ">" else "at least"
            raise fail(
                f"the switch-off threshold {off:g} must be {side} the threshold {threshold:g} "
                f"for a '{ft.comparison}' feature (hysteresis_off "
                f"{'< 1' if ft.comparison == '>' else '> 1'})"
            )
    smoothing = options.get("smoothing_s")
    if smoothing is not None and (
        isinstance(smoothing, bool)
        or not isinstance(smoothing, (int, float))
        or not (math.isfinite(smoothing) and smoothing >= 0)
    ):
        raise fail(
            f"option 'smoothing_s' must be a non-negative number of seconds, got {smoothing!r}"
        )


def _make_twin(spec: FeatureSpec, parsed: Any, twin: Any, fail: Any) -> tuple[FeatureSpec, Any]:
    if isinstance(twin, str):
        twin = {"id": twin}
    if not isinstance(twin, Mapping) or set(twin) - {"id", "name", "description"}:
        raise fail("'twin' must be an id or a table {id, name, description}")
    tid = twin.get("id")
    tname = twin.get("name") or _mirror_name(spec.name)
    if not isinstance(tid, str) or not _ID.match(tid):
        raise fail(f"twin id must be an identifier, got {tid!r}")
    if not tname:
        raise fail(f"give the twin a name: {spec.name!r} has no _right/_left to swap")
    tdesc = twin.get("description") or _mirror_text(spec.description)
    if spec.type == "expr":
        return FeatureSpec(tid, tname, "expr", (), math.nan, MappingProxyType({}),
                           None, tdesc), ("mirror", parsed)  # fmt: skip
    joints = [mirror_joint_name(j) for j in spec.joints]
    order = getattr(get_feature_type(spec.type), "mirror_order", None)
    if order is not None and len(order) == len(joints):
        joints = [joints[i] for i in order]
    return FeatureSpec(tid, tname, spec.type, tuple(joints), spec.threshold,
                       spec.options, None, tdesc), None  # fmt: skip


def _mirror_name(name: str) -> str | None:
    for a, b in (("_right", "_left"), ("_left", "_right")):
        if name.endswith(a):
            return name[: -len(a)] + b
    return None


def _mirror_text(text: str) -> str:
    swap = {"right": "left", "left": "right", "Right": "Left", "Left": "Right"}
    return re.sub(r"\b(right|left|Right|Left)\b", lambda m: swap[m.group(1)], text)


def _resolve_exprs(
    exprs: dict[str, Any],
    twin_of: dict[str, str],
    ids: dict[str, FeatureSpec],
    names: dict[str, FeatureSpec],
    fail: Any,
) -> dict[str, FeatureSpec]:
    # twins of expressions mirror their references: F1 -> F1's twin
    for fid, parsed in list(exprs.items()):
        if isinstance(parsed, tuple) and parsed[0] == "mirror":
            original = parsed[1]

            def mirror_ref(name: str, fid: str = fid) -> str:
                ref = ids.get(name) or names.get(name)
                if ref is None or ref.id not in twin_of:
                    raise fail(f"twin {fid}: {name!r} has no twin to mirror the expression with")
                return twin_of[ref.id]

            exprs[fid] = original.rename(mirror_ref)

    done: dict[str, FeatureSpec] = {}

    def resolve(fid: str, stack: tuple[str, ...]) -> FeatureSpec:
        if fid in done:
            return done[fid]
        spec = ids[fid]
        if fid not in exprs:
            return spec
        if fid in stack:
            raise fail(f"expression cycle: {' -> '.join((*stack, fid))}")
        node = exprs[fid]
        operands = []
        for ref in node.references():
            target = ids.get(ref) or names.get(ref)
            if target is None:
                raise fail(f"feature {fid}: expression {spec.expr or str(node)!r} names unknown "
                           f"feature {ref!r}")  # fmt: skip
            operands.append(resolve(target.id, (*stack, fid)))
        text = spec.expr if spec.expr is not None else str(node)
        done[fid] = replace(spec, expr=text, operands=tuple(operands))
        return done[fid]

    for fid in exprs:
        resolve(fid, ())
    return done
