"""Validated reading of TOML tables into frozen dataclasses.

One place that knows how to check a value's type and shape and how to word the
error: ``rig.toml: cameras.side.K: expected 3x3 numbers``. The rig loader uses
the checks directly for the contract's fixed sections and :func:`load_section`
for the optional tables (``[sim]``, ``[campaign]``, ``[tracker]``), which are
declared as dataclasses whose fields carry their defaults and documentation.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from .errors import RigFileError

T = TypeVar("T")

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")


def toml_key(key: str) -> str:
    """A key as TOML writes it in a dotted path: bare, or quoted (``cameras."../x"``)."""
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key)


def setting(default: Any, doc: str, *, minimum: float | None = None,
            positive: bool = False, maximum: float | None = None) -> Any:
    """A dataclass field for an optional rig table: default, one-line doc, bounds."""
    meta = {"doc": doc, "minimum": minimum, "positive": positive, "maximum": maximum}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults")
    return dataclasses.field(default=default, metadata=meta)


class TableReader:
    """Reads one TOML table, remembering which keys were used.

    ``where`` is the file name shown in errors, ``path`` the key path of the
    table (``cameras.side``). Call :meth:`finish` to reject unknown keys.
    """

    def __init__(self, where: str, table: Any, path: str = "") -> None:
        self.where = where
        self.path = path
        if not isinstance(table, Mapping):
            self.fail("", f"expected a table, got {_kind(table)}")
        self.table: Mapping[str, Any] = table
        self.used: set[str] = set()

    # -- errors -----------------------------------------------------------
    def key_path(self, key: str) -> str:
        return ".".join(p for p in (self.path, key) if p) or "(top level)"

    def fail(self, key: str, message: str) -> typing.NoReturn:
        raise RigFileError(f"{self.where}: {self.key_path(key)}: {message}")

    # -- access -----------------------------------------------------------
    def has(self, key: str) -> bool:
        return key in self.table

    def raw(self, key: str, default: Any = dataclasses.MISSING) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is dataclasses.MISSING:
                self.fail(key, "missing")
            return default
        return self.table[key]

    def sub(self, key: str, *, required: bool = True) -> TableReader | None:
        if key not in self.table and not required:
            self.used.add(key)
            return None
        return TableReader(self.where, self.raw(key), self.key_path(toml_key(key)))

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            known = sorted(self.used)
            hint = f" (known keys: {', '.join(known)})" if known else ""
            self.fail(toml_key(unknown[0]), f"unknown key{hint}")

    # -- typed values ----------------------------------------------------
    def string(self, key: str, default: Any = dataclasses.MISSING) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"expected a non-empty string, got {value!r}")
        if _CONTROL.search(value):
            self.fail(key, f"must not hold control characters (a newline, a tab...), got {value!r}")
        return value

    def number(self, key: str, default: Any = dataclasses.MISSING, *, positive: bool = False,
               minimum: float | None = None, maximum: float | None = None) -> float:
        value = self.raw(key, default)
        return check_number(self, key, value, positive=positive, minimum=minimum, maximum=maximum)

    def integer(self, key: str, default: Any = dataclasses.MISSING, *, positive: bool = False,
                minimum: int | None = None, maximum: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"expected an integer, got {value!r}")
        check_number(self, key, value, positive=positive, minimum=minimum, maximum=maximum)
        return value

    def numbers(self, key: str, length: int | None = None, *, positive: bool = False,
                minimum: float | None = None, maximum: float | None = None,
                lengths: tuple[int, ...] | None = None,
                default: Any = dataclasses.MISSING) -> tuple[float, ...]:
        value = self.raw(key, default)
        return check_numbers(self, key, value, length, positive=positive, minimum=minimum,
                             maximum=maximum, lengths=lengths)

    def matrix(self, key: str, rows: int, cols: int) -> tuple[tuple[float, ...], ...]:
        value = self.raw(key)
        shape = f"expected {rows}x{cols} numbers"
        if not isinstance(value, list) or len(value) != rows:
            self.fail(key, shape)
        out = []
        for row in value:
            if not isinstance(row, list) or len(row) != cols or not all(_is_number(v) for v in row):
                self.fail(key, shape)
            if not all(math.isfinite(v) for v in row):
                self.fail(key, f"{shape}, all finite")
            out.append(tuple(float(v) for v in row))
        return tuple(out)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _kind(value: Any) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean"}.get(
        type(value), type(value).__name__)


def check_number(reader: TableReader, key: str, value: Any, *, positive: bool = False,
                 minimum: float | None = None, maximum: float | None = None) -> float:
    if not _is_number(value) or not math.isfinite(value):
        reader.fail(key, f"expected a number, got {value!r}")
    if positive and value <= 0:
        reader.fail(key, f"must be positive, got {value!r}")
    if minimum is not None and value < minimum:
        reader.fail(key, f"must be at least {plain_number(minimum)}, got {value!r}")
    if maximum is not None and value > maximum:
        reader.fail(key, f"must be at most {plain_number(maximum)}, got {value!r}")
    return float(value)


def plain_number(value: float) -> str:
    """A bound as people write it: 4000000, not 4e+06; 0.5 as 0.5."""
    if float(value).is_integer() and abs(value) < 1e7:
        return str(int(value))
    return f"{value:g}"


def check_numbers(reader: TableReader, key: str, value: Any, length: int | None = None, *,
                  positive: bool = False, minimum: float | None = None,
                  maximum: float | None = None,
                  lengths: tuple[int, ...] | None = None) -> tuple[float, ...]:
    allowed = lengths if lengths is not None else ((length,) if length is not None else None)
    what = (f"{' or '.join(map(str, allowed))} numbers" if allowed else "an array of numbers")
    if not isinstance(value, list) or not all(_is_number(v) for v in value) or not value:
        reader.fail(key, f"expected {what}, got {value!r}")
    if allowed is not None and len(value) not in allowed:
        reader.fail(key, f"expected {what}, got {len(value)}")
    for v in value:
        check_number(reader, key, v, positive=positive, minimum=minimum, maximum=maximum)
    return tuple(float(v) for v in value)


# -- dataclass-declared optional tables ----------------------------------

def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _read_value(reader: TableReader, key: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    tp, _ = _unwrap_optional(tp)
    bounds = {k: meta.get(k) for k in ("minimum", "maximum")}
    positive = bool(meta.get("positive"))
    if tp is bool:
        if not isinstance(value, bool):
            reader.fail(key, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            reader.fail(key, f"expected an integer, got {value!r}")
        check_number(reader, key, value, positive=positive, **bounds)
        return value
    if tp is float:
        return check_number(reader, key, value, positive=positive, **bounds)
    if tp is str:
        if not isinstance(value, str):
            reader.fail(key, f"expected a string, got {value!r}")
        if _CONTROL.search(value):
            reader.fail(key, f"must not hold control characters (a newline, a tab...), got {value!r}")
        return value
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        inner = args[0]
        fixed = None if (len(args) == 2 and args[1] is Ellipsis) else len(args)
        if inner is float or inner is int:
            nums = check_numbers(reader, key, value, fixed, positive=positive, **bounds)
            if inner is int:
                if not all(float(v).is_integer() for v in value) or any(
                        isinstance(v, float) for v in value):
                    reader.fail(key, f"expected integers, got {value!r}")
                return tuple(int(v) for v in nums)
            return nums
        if typing.get_origin(inner) is tuple:
            if not isinstance(value, list) or not value:
                reader.fail(key, f"expected an array of arrays, got {value!r}")
            return tuple(_read_value(reader, key, row, inner, meta) for row in value)
    raise TypeError(f"unsupported setting type {tp!r} for {key}")  # a programming error


def load_section(cls: type[T], reader: TableReader | None) -> T:
    """Build dataclass ``cls`` from a table; absent keys take the field defaults.

    Nested dataclass fields are sub-tables (``[sim.render]``).
    """
    if reader is None:
        return cls()
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            values[f.name] = load_section(tp, reader.sub(f.name, required=False))  # type: ignore[arg-type]
            continue
        if not reader.has(f.name):
            reader.used.add(f.name)
            continue
        raw = reader.raw(f.name)
        values[f.name] = _read_value(reader, f.name, raw, tp, f.metadata)
    reader.finish()
    return cls(**values)


def section_to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass (possibly nested) as plain TOML/JSON-ready data; None left out."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = section_to_dict(value)
        elif value is not None:
            out[f.name] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def _toml(value: Any) -> str:
    """A default as it would be written in the rig file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def describe_section(cls: type, prefix: str) -> list[str]:
    """Lines documenting every key of a declared table, for help and docs."""
    lines = []
    for f in dataclasses.fields(cls):
        hint = typing.get_type_hints(cls)[f.name]
        if dataclasses.is_dataclass(hint):
            lines += describe_section(hint, f"{prefix}.{f.name}")  # type: ignore[arg-type]
            continue
        default = "(built in)" if f.default is None else _toml(f.default)
        bounds = _bounds(f.metadata)
        lines.append(f"{prefix}.{f.name} = {default}  # {f.metadata.get('doc', '')}"
                     + (f" (allowed: {bounds})" if bounds else ""))
    return lines


def _bounds(meta: Mapping[str, Any]) -> str:
    """A setting's allowed range as an interval: ``[0, 1]``, ``(0, 60]``, ``>= 2``."""
    lo, hi, positive = meta.get("minimum"), meta.get("maximum"), meta.get("positive")
    if positive and (lo is None or lo <= 0):
        left, low = "(", "0"
    elif lo is not None:
        left, low = "[", plain_number(lo)
    elif hi is None:
        return ""
    else:
        return f"<= {plain_number(hi)}"
    if hi is None:
        return f"> {low}" if left == "(" else f">= {low}"
    return f"{left}{low}, {plain_number(hi)}]"
