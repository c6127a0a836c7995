"""Generic machinery for typed, frozen configs.

A config is a tree of frozen dataclasses. Every field carries a type annotation and a
docstring (the string literal under it, as in CleanRL's ``Args``); :func:`field_docs`
reads them back for ``--help`` text and docs. One way in:

* :func:`from_dict` builds a config from plain data (YAML/JSON), checking every value's type
  and rejecting unknown keys, with errors that name the dotted field path
  (``td3.batch_size: expected int, got 'abc'``);
* :func:`apply_overrides` folds ``--set a.b=c`` strings (YAML scalars) into that data;
* :func:`load_config` = file + overrides + :func:`from_dict`.

Every number is checked generically before anything reads it: a float must be finite
(``.nan`` and ``.inf`` are refused), and every numeric field must lie in the :class:`Range`
its class declares in ``RANGES`` (a numeric field without one is a programming error,
raised on first use). Cross-field rules live in each class's ``validate()``. Both run from
``__post_init__`` (see :class:`ConfigBase`), so a config built in code is checked exactly
like one read from a file. :func:`to_dict` gives the plain data back, to record next to results.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import itertools
import json
import math
import re
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, Union

import yaml

from mtasp.errors import UserError

C = TypeVar("C", bound="ConfigBase")
_SCIENTIFIC = re.compile(r"^[-+]?([0-9]+(\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")


class ConfigError(UserError):
    """A config value is missing, unknown, mistyped or out of range; the message names its path."""


@dataclasses.dataclass(frozen=True)
class Range:
    """The values a numeric field may take: ``low`` to ``high``, each end closed unless marked open."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False

    def problem(self, value: float) -> str | None:
        """Why ``value`` is out of this range (``None`` if it is in)."""
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be a finite number, got {value}"
        below = value <= self.low if self.low_open else value < self.low
        above = value >= self.high if self.high_open else value > self.high
        if not (below or above):
            return None
        return f"must be in {'(' if self.low_open else '['}{_number(self.low)}, " \
               f"{_number(self.high)}{')' if self.high_open else ']'}, got {value}"


def _number(bound: float) -> str:
    return str(int(bound)) if float(bound).is_integer() and abs(bound) < 1e16 else str(bound)


class ConfigBase:
    """Mixin for config dataclasses: ranges, then ``validate()``, run after construction.

    Subclasses are ``@dataclass(frozen=True)``, declare a :class:`Range` for each numeric
    field (int, float, optional or tuple of them) in ``RANGES``, and override :meth:`validate`
    for cross-field rules, raising :class:`ConfigError` via :meth:`fail` with the field's own
    name; :func:`from_dict` prefixes the path of the enclosing config.
    """

    # Set by @dataclass on each subclass; declared so that the type checker knows a config
    # class is a dataclass (dataclasses.fields, from_dict).
    __dataclass_fields__: typing.ClassVar[dict[str, dataclasses.Field[Any]]]

    RANGES: ClassVar[dict[str, Range]] = {}

    def __post_init__(self) -> None:
        self.check_ranges()
        self.validate()

    def check_ranges(self) -> None:
        """Every numeric field finite and within its declared :class:`Range`."""
        cls = type(self)
        for name in _numeric_fields(cls):
            if name not in cls.RANGES:
                raise TypeError(f"{cls.__name__}.{name}: a numeric config field needs a Range in RANGES")
            value = getattr(self, name)
            for number in value if isinstance(value, tuple) else (value,):
                problem = None if number is None else cls.RANGES[name].problem(number)
                if problem:
                    self.fail(name, problem)

    def validate(self) -> None:
        """Check cross-field constraints; raise :class:`ConfigError` if violated."""

    def fail(self, field_name: str, message: str) -> typing.NoReturn:
        raise ConfigError(f"{field_name}: {message}")


_NUMERIC_FIELDS: dict[type, tuple[str, ...]] = {}  # class -> its numeric fields (hints are slow to read)


def _numeric_fields(cls: type[ConfigBase]) -> tuple[str, ...]:
    """The fields of ``cls`` whose annotation holds an int or a float (bools excluded)."""
    if cls not in _NUMERIC_FIELDS:
        hints = typing.get_type_hints(cls)
        _NUMERIC_FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls) if _holds_number(hints[f.name]))
    return _NUMERIC_FIELDS[cls]


def _holds_number(annotation: Any) -> bool:
    if annotation in (int, float):
        return True
    return typing.get_origin(annotation) in (Union, types.UnionType, tuple) and any(
        _holds_number(arg) for arg in typing.get_args(annotation) if arg is not Ellipsis)


# --------------------------------------------------------------------------- building


def from_dict(cls: type[C], data: Mapping[str, Any] | None, path: str = "") -> C:
    """Build the config ``cls`` from plain data; missing keys take their defaults."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or '<root>'}: expected a mapping, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = _join(path, unknown[0])
        renamed = getattr(cls, "RENAMED_KEYS", {}).get(unknown[0])
        if renamed is not None:
            raise ConfigError(f"{where}: this key was renamed {_join(path, renamed)}; use that name")
        raise ConfigError(unknown_key_message(where, list(fields)))
    hints = typing.get_type_hints(cls)
    values = {name: _convert(hints[name], data[name], _join(path, name)) for name in data}
    try:
        return cls(**values)
    except ConfigError as error:
        raise ConfigError(f"{_join(path, str(error))}") from None


def unknown_key_message(where: str, known: list[str]) -> str:
    """``where: unknown key``, then the closest known key (difflib) if one is close, else them all."""
    name = where.rsplit(".", 1)[-1]
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if close:
        return f"{where}: unknown key; did you mean '{where[:-len(name)]}{close[0]}'?"
    return f"{where}: unknown key; known keys: {', '.join(known)} (see `mtasp config show`)"


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _type_name(annotation: Any) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def _convert(annotation: Any, value: Any, path: str) -> Any:
    """Check ``value`` against ``annotation`` and convert it (lists -> tuples, int -> float)."""
    origin = typing.get_origin(annotation)
    if isinstance(annotation, type) and issubclass(annotation, ConfigBase):  # a nested config
        return from_dict(annotation, value, path)
    if origin in (Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        for option in (o for o in options if o is not type(None)):
            try:
                return _convert(option, value, path)
            except ConfigError:
                continue
        raise ConfigError(f"{path}: expected {_type_name(annotation)}, got {value!r}")
    if origin is Literal:
        choices = typing.get_args(annotation)
        if value not in choices:
            raise ConfigError(f"{path}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
        return value
    if origin is tuple:
        return _convert_tuple(annotation, value, path)
    return _convert_scalar(annotation, value, path)


def _convert_tuple(annotation: Any, value: Any, path: str) -> tuple:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{path}: expected a list, got {value!r}")
    args = typing.get_args(annotation)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
    if len(args) != len(value):
        raise ConfigError(f"{path}: expected {len(args)} items, got {len(value)}")
    return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))


def _convert_scalar(annotation: Any, value: Any, path: str) -> Any:
    # bool is a subclass of int in Python: reject True for an int field and 1 for a bool one.
    if annotation is bool:
        ok = isinstance(value, bool)
    elif annotation is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif annotation is float:
        if isinstance(value, str) and _SCIENTIFIC.match(value):
            value = float(value)  # YAML 1.1 reads 1e-3 (no dot) as a string; YAML 1.2 and users mean a float
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = _to_float(value) if ok else value  # NaN and infinity are refused by check_ranges
    elif annotation is str:
        ok = isinstance(value, str)
    else:
        raise TypeError(f"{path}: unsupported config annotation {annotation!r}")
    if not ok:
        raise ConfigError(f"{path}: expected {_type_name(annotation)}, got {value!r}")
    return value


def _to_float(value: int | float) -> float:
    try:
        return float(value)
    except OverflowError:  # an int too large for a float
        return math.inf


# --------------------------------------------------------------------------- overrides and files


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"td3.batch_size=128"`` -> ``(["td3", "batch_size"], 128)``; the value is a YAML scalar."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {text!r}: expected KEY=VALUE, e.g. td3.batch_size=128")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as error:
        raise ConfigError(f"{key.strip()}: cannot parse {raw!r} as YAML: {error}") from None
    return key.strip().split("."), value


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """A copy of ``data`` with every ``a.b=c`` override set (unknown keys fail in from_dict)."""
    result = json.loads(json.dumps(dict(data)))  # deep copy of plain data
    for text in overrides:
        keys, value = parse_override(text)
        node = result
        for i, key in enumerate(keys[:-1]):
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{'.'.join(keys[:i + 1])}: is a value, cannot set {keys[i + 1]!r} in it")
            node = child
        node[keys[-1]] = value
    return result


def read_file(path: str | Path) -> dict[str, Any]:
    """Plain data from a YAML or JSON file (JSON is YAML)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise ConfigError(f"cannot read config file {path}: {error.strerror}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"config file {path} is not valid YAML: {error}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: expected a mapping at the top level")
    return data


def load_config(cls: type[C], path: str | Path | None = None, overrides: Iterable[str] = ()) -> C:
    """Defaults, then the file at ``path`` (if any), then ``--set`` overrides, validated."""
    data = read_file(path) if path is not None else {}
    return from_dict(cls, apply_overrides(data, overrides))


# --------------------------------------------------------------------------- recording


def to_dict(config: Any) -> dict[str, Any]:
    """Plain, YAML/JSON-safe data of a config tree (tuples become lists)."""
    config = unwrap(config)
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def _plain(value: Any) -> Any:
    value = unwrap(value)
    if dataclasses.is_dataclass(value):
        return to_dict(value)
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def save_config(config: Any, path: str | Path) -> None:
    """Write ``config`` as YAML (``.yaml``/``.yml``) or JSON (anything else)."""
    path = Path(path)
    data = to_dict(config)
    if path.suffix in (".yaml", ".yml"):
        path.write_text(yaml.safe_dump(data, sort_keys=False))
    else:
        path.write_text(json.dumps(data, indent=2) + "\n")


def field_docs(cls: type) -> dict[str, str]:
    """Each field's docstring (the string literal right below it in the class body)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    class_def = tree.body[0]
    if not isinstance(class_def, ast.ClassDef):
        raise TypeError(f"{cls!r} is not a class")
    body = class_def.body
    docs: dict[str, str] = {}
    for node, following in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(following.value.value)
    return docs


def leaf_paths(cls: type, prefix: str = "") -> list[str]:
    """Dotted paths of every non-config field of ``cls``, depth first."""
    hints = typing.get_type_hints(cls)
    paths: list[str] = []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            paths += leaf_paths(hints[f.name], _join(prefix, f.name))
        else:
            paths.append(_join(prefix, f.name))
    return paths


# --------------------------------------------------------------------------- read tracking


class ReadTracker:
    """A read-only view of a config that records which fields the code reads.

    ``tracked = ReadTracker(config)``; pass ``tracked`` wherever the config goes; then
    ``tracked.reads`` holds the dotted paths of every leaf field read. It answers "does
    this field do anything?" (Acme shipped two fields that did nothing). :func:`to_dict`
    and :func:`unwrap` look through it without recording.
    """

    def __init__(self, config: Any, prefix: str = "", reads: set[str] | None = None) -> None:
        object.__setattr__(self, "_config", config)
        object.__setattr__(self, "_prefix", prefix)
        object.__setattr__(self, "reads", set() if reads is None else reads)

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._config, name)
        path = _join(self._prefix, name)
        if dataclasses.is_dataclass(value):
            return ReadTracker(value, path, self.reads)
        if name in {f.name for f in dataclasses.fields(self._config)}:
            self.reads.add(path)
        return value

    def __setattr__(self, name: str, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __repr__(self) -> str:
        return f"ReadTracker({self._config!r})"


def unwrap(config: Any) -> Any:
    """The config behind a :class:`ReadTracker` (or ``config`` itself)."""
    return object.__getattribute__(config, "_config") if isinstance(config, ReadTracker) else config
