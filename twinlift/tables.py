"""The one typed reader of TOML tables: every error names its dotted key, one wording.

Every part of TwinLift reads its tables (a mission's ``[system]``, the emulator's
``[emulator]``, the router's ``[router]``, the swing sensor's file) through
:class:`Table`, so a wrong value reads the same everywhere::

    my.toml: system.m1: 1675 is outside the allowed range [0.05, 50] kg (masses are in kg, not g)
    my.toml: flight.takeof: unknown key (did you mean 'takeoff'?)
    my.toml: links.vehicles[1]: must be a string, got 14541

Each package passes its own :class:`~twinlift.errors.ConfigError` subclass as
``error``, so callers catch their package's error while the wording stays one.
:func:`read_toml` reads a file and turns every way it can be wrong (missing,
unreadable, not UTF-8, not TOML) into the same kind of error.
"""

from __future__ import annotations

import difflib
import ipaddress
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar, overload

from twinlift.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - the companion computer's Python 3.10
    import tomli as tomllib

__all__ = ["REQUIRED", "Table", "dump_toml", "read_toml", "parse_toml", "suggest"]

E = TypeVar("E", bound=ConfigError)
T = TypeVar("T")


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: Default meaning "the key must be there".
REQUIRED: Any = _Required()


def suggest(name: str, known: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest known name, else the known names."""
    names = sorted(known)
    close = difflib.get_close_matches(name, names, n=1)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f" (known: {', '.join(names)})" if names else ""


def parse_toml(
    text: str, source: str | None = None, *, error: type[ConfigError] = ConfigError
) -> dict[str, Any]:
    """Parse TOML text; a syntax error becomes ``error`` naming ``source`` and the line."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error("", f"not valid TOML: {exc}", source) from None


def read_toml(
    path: str | os.PathLike[str],
    *,
    error: type[ConfigError] = ConfigError,
    key: str = "",
) -> dict[str, Any]:
    """Read and parse a TOML file; every failure is ``error`` naming the file.

    Parameters
    ----------
    path
        The file.
    error
        The package's config error class.
    key
        The option that named the file (``--config``), for the message.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise error(key, f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise error(
            "",
            f"not UTF-8 text (byte {exc.start}, line {line}): save the file as UTF-8",
            str(p),
        ) from None
    return parse_toml(text, str(p), error=error)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class Table:
    """Typed reads from one TOML table, each error naming its dotted key.

    Parameters
    ----------
    data
        The parsed table (``None`` reads as an empty table).
    key
        Dotted key of this table (``""`` for the top level).
    source
        Where it came from, for messages.
    error
        The :class:`ConfigError` subclass to raise.

    Every read marks its key as used; :meth:`done` refuses the keys nobody read.
    """

    def __init__(
        self,
        data: Any,
        key: str = "",
        source: str | None = None,
        *,
        error: type[ConfigError] = ConfigError,
    ) -> None:
        self.key = key
        self.source = source
        self.error_type = error
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise error(key, f"must be a table, got {type(data).__name__}", source)
        self.data: Mapping[str, Any] = data
        self.used: set[str] = set()

    # -- bookkeeping --------------------------------------------------------------------

    def dotted(self, name: str) -> str:
        """The dotted key of ``name`` in this table."""
        return f"{self.key}.{name}" if self.key else name

    def error(self, name: str, message: str) -> ConfigError:
        """The error to raise for key ``name`` (``""``: the table itself)."""
        return self.error_type(self.dotted(name) if name else self.key, message, self.source)

    def has(self, name: str) -> bool:
        return name in self.data

    def keys(self) -> list[str]:
        return list(self.data)

    def items(self) -> list[tuple[str, Any]]:
        """The raw ``(key, value)`` pairs (not marked used)."""
        return list(self.data.items())

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)

    def get(self, name: str, default: Any = REQUIRED) -> Any:
        """The raw value of ``name`` (marked used), ``default`` when absent."""
        self.used.add(name)
        if name not in self.data:
            if default is REQUIRED:
                raise self.error(name, "missing")
            return default
        return self.data[name]

    def done(self, allowed: Iterable[str] = ()) -> None:
        """Refuse every key not read (nor in ``allowed``), suggesting the nearest known one."""
        known = self.used | set(allowed)
        unknown = [k for k in self.data if k not in known]
        if unknown:
            raise self.error(unknown[0], "unknown key" + suggest(unknown[0], known))

    # -- scalars ------------------------------------------------------------------------

    @overload
    def number(
        self,
        name: str,
        default: None,
        *,
        lo: float | None = ...,
        hi: float | None = ...,
        hint: str = ...,
    ) -> float | None: ...

    @overload
    def number(
        self,
        name: str,
        default: float = ...,
        *,
        lo: float | None = ...,
        hi: float | None = ...,
        hint: str = ...,
    ) -> float: ...

    def number(
        self,
        name: str,
        default: Any = REQUIRED,
        *,
        lo: float | None = None,
        hi: float | None = None,
        hint: str = "",
    ) -> float | None:
        """A finite number within ``[lo, hi]``; ``hint`` (" kg ...") follows the range.

        With ``default=None`` an absent key reads as None.
        """
        v = self.get(name, default)
        if v is None and default is None:
            return None
        return self.check_number(name, v, lo=lo, hi=hi, hint=hint)

    def check_number(
        self,
        name: str,
        v: Any,
        *,
        lo: float | None = None,
        hi: float | None = None,
        hint: str = "",
    ) -> float:
        """``v`` as a finite float within ``[lo, hi]``, else the error for ``name``."""
        if not _is_number(v):
            raise self.error(name, f"must be a number, got {v!r}")
        if not math.isfinite(v):
            raise self.error(name, f"must be finite, got {v!r}")
        x = float(v)
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            rng = f"[{-math.inf if lo is None else lo:g}, {math.inf if hi is None else hi:g}]"
            raise self.error(name, f"{x:g} is outside the allowed range {rng}{hint}")
        return x

    @overload
    def positive(
        self,
        name: str,
        default: None,
        *,
        lo: float | None = ...,
        hi: float | None = ...,
        hint: str = ...,
    ) -> float | None: ...

    @overload
    def positive(
        self,
        name: str,
        default: float = ...,
        *,
        lo: float | None = ...,
        hi: float | None = ...,
        hint: str = ...,
    ) -> float: ...

    def positive(
        self,
        name: str,
        default: Any = REQUIRED,
        *,
        lo: float | None = None,
        hi: float | None = None,
        hint: str = "",
    ) -> float | None:
        """A number > 0 (then within ``[lo, hi]``); ``default=None``: None when absent."""
        v = self.number(name, default)
        if v is None:
            return None
        if v <= 0:
            raise self.error(name, f"must be positive, got {v:g}{hint}")
        if hi is not None and v > hi and lo is None:
            raise self.error(name, f"{v:g} is outside the allowed range (0, {hi:g}]{hint}")
        return self.check_number(name, v, lo=lo, hi=hi, hint=hint)

    @overload
    def integer(
        self, name: str, default: None, *, lo: int | None = ..., hi: int | None = ...
    ) -> int | None: ...

    @overload
    def integer(
        self, name: str, default: int = ..., *, lo: int | None = ..., hi: int | None = ...
    ) -> int: ...

    def integer(
        self, name: str, default: Any = REQUIRED, *, lo: int | None = None, hi: int | None = None
    ) -> int | None:
        """An integer within ``[lo, hi]``; ``default=None``: None when absent."""
        v = self.get(name, default)
        if v is None and default is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"must be an integer, got {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.error(
                name,
                f"{v} is outside the allowed range [{'-inf' if lo is None else lo}, "
                f"{'inf' if hi is None else hi}]",
            )
        return v

    def boolean(self, name: str, default: Any = REQUIRED) -> bool:
        """``true`` or ``false``."""
        v = self.get(name, default)
        if not isinstance(v, bool):
            raise self.error(name, f"must be true or false, got {v!r}")
        return v

    @overload
    def string(self, name: str, default: None, *, non_empty: bool = ...) -> str | None: ...

    @overload
    def string(self, name: str, default: str = ..., *, non_empty: bool = ...) -> str: ...

    def string(self, name: str, default: Any = REQUIRED, *, non_empty: bool = False) -> str | None:
        """A string (not empty with ``non_empty``); ``default=None``: None when absent."""
        v = self.get(name, default)
        if v is None and default is None:
            return None
        if not isinstance(v, str):
            raise self.error(name, f"must be a string, got {v!r}")
        if non_empty and not v:
            raise self.error(name, "must not be empty")
        return v

    def choice(self, name: str, default: Any, choices: Sequence[str]) -> str:
        """One of ``choices`` (strings)."""
        v = self.get(name, default)
        if v not in choices:
            near = suggest(str(v), choices) if isinstance(v, str) else ""
            hint = near if "did you mean" in near else ""
            raise self.error(name, f"must be one of {', '.join(choices)}, got {v!r}{hint}")
        return str(v)

    def host(self, name: str, default: Any = REQUIRED) -> str:
        """An IPv4 address."""
        v: str = self.string(name, default)
        try:
            ipaddress.IPv4Address(v)
        except ValueError:
            raise self.error(name, f"must be an IPv4 address, got {v!r}") from None
        return v

    # -- sequences and tables -----------------------------------------------------------

    def vector(
        self,
        name: str,
        n: int,
        default: Any = REQUIRED,
        *,
        positive: bool = False,
        lo: float | None = None,
        hi: float | None = None,
        hint: str = "",
    ) -> tuple[float, ...]:
        """A list of ``n`` finite numbers (each > 0 with ``positive``, within ``[lo, hi]``)."""
        v = self.get(name, default)
        if not isinstance(v, list | tuple) or len(v) != n:
            raise self.error(name, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for i, x in enumerate(v):
            item = f"{name}[{i}]"
            if not _is_number(x) or not math.isfinite(x):
                raise self.error(item, f"must be a finite number, got {x!r}")
            if positive and x <= 0:
                raise self.error(item, f"must be positive, got {x!r}")
            out.append(self.check_number(item, x, lo=lo, hi=hi, hint=hint))
        return tuple(out)

    def matrix(
        self, name: str, rows: int, cols: int, default: Any = REQUIRED
    ) -> tuple[tuple[float, ...], ...]:
        """``rows`` lists of ``cols`` finite numbers."""
        v = self.get(name, default)
        if not isinstance(v, list | tuple) or len(v) != rows:
            raise self.error(name, f"must be {rows} rows of {cols} numbers")
        out = []
        for i, row in enumerate(v):
            if not isinstance(row, list | tuple) or len(row) != cols:
                raise self.error(f"{name}[{i}]", f"must be {cols} numbers, got {row!r}")
            cells = []
            for j, x in enumerate(row):
                if not _is_number(x) or not math.isfinite(x):
                    raise self.error(f"{name}[{i}][{j}]", f"must be a finite number, got {x!r}")
                cells.append(float(x))
            out.append(tuple(cells))
        return tuple(out)

    def strings(self, name: str, default: Any = REQUIRED, *, n: int | None = None) -> list[str]:
        """A list of strings (of length ``n`` if given); a single string reads as a list of one."""
        v = self.get(name, default)
        if isinstance(v, str) and n in (None, 1):
            v = [v]
        if not isinstance(v, list | tuple) or (n is not None and len(v) != n):
            what = f"a list of {n} strings" if n is not None else "a string or a list of strings"
            raise self.error(name, f"must be {what}, got {v!r}")
        for i, s in enumerate(v):
            if not isinstance(s, str):
                raise self.error(f"{name}[{i}]", f"must be a string, got {s!r}")
        return list(v)

    def table(self, name: str, default: Any = None) -> Table:
        """The sub-table ``name``; absent: an empty table (or missing, with ``REQUIRED``)."""
        if default is REQUIRED and name not in self.data:
            self.used.add(name)
            raise self.error(name, "missing table")
        v = self.get(name, {} if default is None else default)
        return Table(v, self.dotted(name), self.source, error=self.error_type)

    def tables(self, name: str, default: Any = ()) -> list[Table]:
        """An array of tables (``[[name]]`` or a list of inline tables)."""
        v = self.get(name, default)
        if not isinstance(v, list | tuple):
            raise self.error(name, f"must be a list of tables, got {type(v).__name__}")
        return [
            Table(x, f"{self.dotted(name)}[{i}]", self.source, error=self.error_type)
            for i, x in enumerate(v)
        ]

    def convert(self, name: str, default: Any, parse: Callable[[Any], T]) -> T:
        """``parse(value)``; a ``ValueError`` it raises becomes this key's error."""
        v = self.get(name, default)
        try:
            return parse(v)
        except ConfigError:
            raise
        except ValueError as exc:
            raise self.error(name, str(exc)) from None


# -- writing -------------------------------------------------------------------------------


def _toml_value(v: Any, key: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(key, f"cannot write {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic strings
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x, key) for x in v) + "]"
    if hasattr(v, "tolist"):
        return _toml_value(v.tolist(), key)
    raise ConfigError(key, f"cannot write a {type(v).__name__} to TOML")


def dump_toml(data: Mapping[str, Any]) -> str:
    """TOML text of nested tables of scalars and arrays (enough for mission files).

    Lists of tables are written inline (``waypoints = [{xi1 = [...], ...}]``).
    """
    lines: list[str] = []

    def inline(v: Any, key: str) -> str:
        if isinstance(v, Mapping):
            return "{" + ", ".join(f"{k} = {inline(x, f'{key}.{k}')}" for k, x in v.items()) + "}"
        if isinstance(v, list | tuple) and any(isinstance(x, Mapping) for x in v):
            return "[" + ", ".join(inline(x, key) for x in v) + "]"
        return _toml_value(v, key)

    def table(d: Mapping[str, Any], path: list[str]) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, Mapping)}
        subs = {k: v for k, v in d.items() if isinstance(v, Mapping)}
        if path and (scalars or not subs):
            lines.append(f"[{'.'.join(path)}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {inline(v, '.'.join([*path, k]))}")
        if scalars:
            lines.append("")
        for k, v in subs.items():
            table(v, [*path, k])

    table(data, [])
    return "\n".join(lines) + "\n"
