"""Typed, bounded configuration sections loaded from TOML.

A section is a frozen dataclass whose fields are declared with :func:`bounded`, :func:`choice`,
:func:`text`, :func:`flag`, :func:`floats` or :func:`section`.  Loading a mapping checks every
field (type, bounds, allowed choices, unknown keys) and reports **all** problems together in one
:class:`~ecu.errors.ConfigError`, each naming the dotted field, the value and the allowed range::

    hitch.max_voltage: expected 0.1..9.7 V, got 12.0

Sections built in code are checked too (``__post_init__`` of :class:`Section`).
A section may add cross-field checks by overriding :meth:`Section.cross_check`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from ecu.errors import ConfigError, EcuError

T = TypeVar("T", bound="Section")

_KIND = "ecu_kind"


def bounded(default: float | int, lo: float | int, hi: float | int, unit: str = "",
            doc: str = "") -> Any:
    """A number (int or float, from the annotation) that must lie in ``lo..hi`` inclusive."""
    return dataclasses.field(default=default, metadata={_KIND: "number", "lo": lo, "hi": hi,
                                                        "unit": unit, "doc": doc})


def choice(default: str, options: typing.Iterable[str], doc: str = "") -> Any:
    """A string that must be one of ``options``."""
    return dataclasses.field(default=default, metadata={_KIND: "choice",
                                                        "options": tuple(options), "doc": doc})


def text(default: str = "", doc: str = "") -> Any:
    """A free string (a path, a device name, an interface channel)."""
    return dataclasses.field(default=default, metadata={_KIND: "text", "doc": doc})


def flag(default: bool, doc: str = "") -> Any:
    """A boolean."""
    return dataclasses.field(default=default, metadata={_KIND: "flag", "doc": doc})


def floats(default: typing.Sequence[float], lo: float, hi: float, unit: str = "",
           min_len: int = 0, max_len: int = 1000, doc: str = "") -> Any:
    """A list of numbers, each in ``lo..hi`` (stored as a tuple)."""
    return dataclasses.field(default=tuple(default),
                             metadata={_KIND: "floats", "lo": lo, "hi": hi, "unit": unit,
                                       "min_len": min_len, "max_len": max_len, "doc": doc})


def section(cls: type, doc: str = "") -> Any:
    """A nested section (a TOML table)."""
    return dataclasses.field(default_factory=cls, metadata={_KIND: "section", "cls": cls,
                                                            "doc": doc})


def sections(cls: type, default: typing.Sequence[Any] = (), doc: str = "") -> Any:
    """A list of nested sections (a TOML array of tables), stored as a tuple."""
    return dataclasses.field(default=tuple(default), metadata={_KIND: "sections", "cls": cls,
                                                               "doc": doc})


def _fmt_range(lo: float, hi: float, unit: str) -> str:
    return f"{lo:g}..{hi:g}" + (f" {unit}" if unit else "")


def _is_int_field(f: dataclasses.Field, owner: type) -> bool:
    hints = typing.get_type_hints(owner)
    return hints.get(f.name) is int


def _check_value(owner: type, f: dataclasses.Field, value: Any, path: str,
                 problems: list[str]) -> Any:
    """Check one raw value; return the converted value (or the default when it is bad)."""
    meta = f.metadata
    kind = meta.get(_KIND)
    if kind == "number":
        want_int = _is_int_field(f, owner)
        rng = _fmt_range(meta["lo"], meta["hi"], meta["unit"])
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            problems.append(f"{path}: expected a number {rng}, got {value!r}")
            return f.default
        if want_int and not (isinstance(value, int) or float(value).is_integer()):
            problems.append(f"{path}: expected an integer {rng}, got {value!r}")
            return f.default
        if isinstance(value, float) and math.isnan(value) or not (meta["lo"] <= value <= meta["hi"]):
            problems.append(f"{path}: expected {rng}, got {value!r}")
            return f.default
        return int(value) if want_int else float(value)
    if kind == "choice":
        if value not in meta["options"]:
            problems.append(f"{path}: expected one of {', '.join(meta['options'])}, got {value!r}")
            return f.default
        return value
    if kind == "text":
        if not isinstance(value, str):
            problems.append(f"{path}: expected a string, got {value!r}")
            return f.default
        return value
    if kind == "flag":
        if not isinstance(value, bool):
            problems.append(f"{path}: expected true or false, got {value!r}")
            return f.default
        return value
    if kind == "floats":
        rng = _fmt_range(meta["lo"], meta["hi"], meta["unit"])
        if not isinstance(value, (list, tuple)):
            problems.append(f"{path}: expected a list of numbers {rng}, got {value!r}")
            return f.default
        if not (meta["min_len"] <= len(value) <= meta["max_len"]):
            problems.append(f"{path}: expected {meta['min_len']}..{meta['max_len']} numbers, "
                            f"got {len(value)}")
            return f.default
        out = []
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    (isinstance(v, float) and math.isnan(v)) or not (meta["lo"] <= v <= meta["hi"]):
                problems.append(f"{path}[{i}]: expected {rng}, got {v!r}")
                return f.default
            out.append(float(v))
        return tuple(out)
    if kind == "section":
        if isinstance(value, meta["cls"]):
            problems.extend(check(value, path))
            return value
        if not isinstance(value, dict):
            problems.append(f"{path}: expected a table, got {value!r}")
            return f.default_factory()  # type: ignore[misc]
        return _build(meta["cls"], value, path, problems)
    if kind == "sections":
        if not isinstance(value, (list, tuple)):
            problems.append(f"{path}: expected an array of tables, got {value!r}")
            return f.default
        items = []
        for i, item in enumerate(value):
            if isinstance(item, meta["cls"]):
                problems.extend(check(item, f"{path}[{i}]"))
                items.append(item)
            elif isinstance(item, dict):
                items.append(_build(meta["cls"], item, f"{path}[{i}]", problems))
            else:
                problems.append(f"{path}[{i}]: expected a table, got {item!r}")
        return tuple(items)
    raise TypeError(f"{owner.__name__}.{f.name}: declare it with bounded/choice/text/flag/...")


def _build(cls: type[T], data: dict[str, Any], prefix: str, problems: list[str]) -> T:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    renamed = getattr(cls, "RENAMED", {})
    for key in data:
        if key in renamed:
            problems.append(f"{_join(prefix, key)}: renamed to {_join(prefix, renamed[key])} "
                            f"(write {renamed[key]} = {data[key]!r}), got {key} = {data[key]!r}")
        elif key in getattr(cls, "REMOVED", {}):
            problems.append(f"{_join(prefix, key)}: removed ({cls.REMOVED[key]}), "
                            f"got {key} = {data[key]!r}")
        elif key not in fields:
            problems.append(f"{_join(prefix, key)}: unknown key (allowed: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _check_value(cls, f, data[name], _join(prefix, name), problems)
    before = len(problems)
    obj = object.__new__(cls)
    # Fill defaults then overrides without running __post_init__ twice.
    for name, f in fields.items():
        if name in kwargs:
            val = kwargs[name]
        elif f.default is not dataclasses.MISSING:
            val = f.default
        else:
            val = f.default_factory()  # type: ignore[misc]
        object.__setattr__(obj, name, val)
    if len(problems) == before:
        problems.extend(_join(prefix, p) for p in obj.cross_check())
    return obj


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def check(obj: "Section", prefix: str = "") -> list[str]:
    """Return every problem of an already built section (recursively)."""
    problems: list[str] = []
    for f in dataclasses.fields(obj):
        _check_value(type(obj), f, getattr(obj, f.name), _join(prefix, f.name), problems)
    if not problems:
        problems.extend(_join(prefix, p) for p in obj.cross_check())
    return problems


def read_text_file(path: str | Path, what: str, error: type[EcuError] = ConfigError) -> str:
    """The text of ``path`` (UTF-8); a missing, unreadable or binary file is one ``error``
    naming the file and ``what`` it should be (e.g. 'a TOML config')."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: not found; expected {what}") from None
    except UnicodeDecodeError as e:
        raise error(f"{p}: not a UTF-8 text file (byte {e.start}: {e.reason}); "
                    f"expected {what}") from None
    except OSError as e:
        raise error(f"{p}: cannot read {what}: {e.strerror or e}") from None


def read_toml_file(path: str | Path, what: str, error: type[EcuError] = ConfigError) -> dict:
    """:func:`read_text_file`, parsed as TOML (a syntax error is an ``error`` too)."""
    try:
        return tomllib.loads(read_text_file(path, what, error))
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: invalid TOML: {e}") from None


@dataclasses.dataclass(frozen=True)
class Section:
    """Base of every config section: checks its fields when built in code."""

    def __post_init__(self) -> None:
        problems = check(self)
        if problems:
            raise ConfigError(problems)

    def cross_check(self) -> list[str]:
        """Checks between fields; return messages like ``'a_max: must be >= a_min (got ...)'``."""
        return []

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
        """Build from a mapping (a parsed TOML table); raise one ConfigError with every problem."""
        problems: list[str] = []
        obj = _build(cls, data, prefix, problems)
        if problems:
            raise ConfigError(problems)
        return obj

    @classmethod
    def from_toml(cls: type[T], path: str | Path) -> T:
        """Load a TOML file; syntax errors and field problems become a ConfigError."""
        data = read_toml_file(path, "a TOML config")
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping (TOML-able) of this section."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Section):
                out[f.name] = v.to_dict()
            elif isinstance(v, tuple) and v and isinstance(v[0], Section):
                out[f.name] = [x.to_dict() for x in v]
            elif isinstance(v, tuple):
                out[f.name] = list(v)
            else:
                out[f.name] = v
        return out

    def replace(self: T, **changes: Any) -> T:
        """A copy with some fields changed (checked again)."""
        return dataclasses.replace(self, **changes)


_INTERNAL = {os.path.abspath(__file__), os.path.abspath(dataclasses.__file__)}


def leaf_paths(cls: type, prefix: str = "") -> dict[str, tuple[type, str]]:
    """Every key of section class ``cls``: dotted path -> (owning section class, field name)."""
    out: dict[str, tuple[type, str]] = {}
    for f in dataclasses.fields(cls):
        if f.metadata.get(_KIND) == "section":
            out.update(leaf_paths(f.metadata["cls"], _join(prefix, f.name)))
        else:
            out[_join(prefix, f.name)] = (cls, f.name)
    return out


@contextlib.contextmanager
def track_reads() -> typing.Iterator[set[tuple[type, str]]]:
    """Record which config fields the code reads while the block runs (as Klipper tracks the
    options it was asked for): yields a set that fills with (section class, field name).

    Reads by this module, by :mod:`dataclasses` and by ``cross_check`` methods (checks,
    ``replace``, ``to_dict``) do not count: only code that uses a value.  For tests (it slows every config attribute access).
    """
    reads: set[tuple[type, str]] = set()
    get = object.__getattribute__

    def tracking(self: Any, name: str) -> Any:
        if name in type(self).__dataclass_fields__:
            code = sys._getframe(1).f_code
            if code.co_name != "cross_check" and \
                    os.path.abspath(code.co_filename) not in _INTERNAL:
                reads.add((type(self), name))
        return get(self, name)

    Section.__getattribute__ = tracking  # type: ignore[method-assign]
    try:
        yield reads
    finally:
        del Section.__getattribute__


def to_toml(data: dict[str, Any]) -> str:
    """Serialise a nested mapping of scalars/lists/tables to TOML text (small, dependency-free)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} to TOML")

    def table(d: dict[str, Any], name: str) -> None:
        simple = {k: v for k, v in d.items() if not isinstance(v, dict)
                  and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        nested = {k: v for k, v in d.items() if k not in simple}
        if name and simple:
            lines.append(f"[{name}]")
        for k, v in simple.items():
            lines.append(f"{k} = {scalar(v)}")
        if simple:
            lines.append("")
        for k, v in nested.items():
            sub = f"{name}.{k}" if name else k
            if isinstance(v, dict):
                table(v, sub)
            else:
                for item in v:
                    lines.append(f"[[{sub}]]")
                    for kk, vv in item.items():
                        lines.append(f"{kk} = {scalar(vv)}")
                    lines.append("")

    table(data, "")
    return "\n".join(lines).rstrip() + "\n"
