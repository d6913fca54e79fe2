"""Strict reading of experiment files: typed access with key paths, lines and suggestions.

Every problem raises a subclass of :class:`ExperimentError` whose message reads
``FILE:LINE: KEY.PATH: what is wrong (expected ...)``. tomllib reports lines for
syntax errors only; for the other errors :class:`Locator` finds the line of a key
by scanning the text (best effort: table headers, ``[[array]]`` tables, dotted
keys; a key inside an inline table gets the line of the table).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

from legbots_core import inputs
from legbots_core.errors import LegbotsError


class ExperimentError(LegbotsError):
    """An experiment or campaign file is invalid.

    Attributes:
        source: the file (or a label for text).
        key: dotted key path of the offending entry (``optimizer.tolfun``), or "".
        reason: what is wrong and what was expected.
        line: 1-based line in the file, when known.
    """

    def __init__(self, source: str, key: str, reason: str, line: int | None = None) -> None:
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {key}: {reason}" if key else f"{where}: {reason}")
        self.source, self.key, self.reason, self.line = source, key, reason, line


class ExperimentSyntaxError(ExperimentError):
    """The file is not valid TOML."""


class UnknownKeyError(ExperimentError):
    """A key (or a robot or gait parameter) that does not exist; the message suggests one."""


class MissingKeyError(ExperimentError):
    """A required section or key is absent."""


class WrongTypeError(ExperimentError):
    """A value of the wrong type (a string for a number, a table for a list, ...)."""


class InvalidValueError(ExperimentError):
    """A value of the right type that is not acceptable (not one of the choices, ...)."""


class OutOfRangeError(InvalidValueError):
    """A number outside its allowed range (NaN and infinities included)."""


def suggestion(name: str, known: Collection[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest known name, or ""."""
    lower = {k.lower(): k for k in known}
    if name.lower() in lower:
        return f" (did you mean '{lower[name.lower()]}'?)"
    close = difflib.get_close_matches(name.lower(), list(lower), n=1, cutoff=0.6)
    return f" (did you mean '{lower[close[0]]}'?)" if close else ""


_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_SIMPLE = r"""[A-Za-z0-9_-]+|"[^"]*"|'[^']*'"""
_KEY = re.compile(rf"^\s*((?:{_SIMPLE})(?:\s*\.\s*(?:{_SIMPLE}))*)\s*=")
_PART = re.compile(_SIMPLE)


def _parts(dotted: str) -> list[str]:
    return [p.strip("\"'") for p in _PART.findall(dotted)]


class Locator:
    """Line numbers of key paths in a TOML text (best effort).

    Paths are dotted with array-of-tables indices: ``campaign.variant[1].gait.fixed.freq``.
    """

    def __init__(self, text: str) -> None:
        self.lines: dict[str, int] = {}
        counts: dict[str, int] = {}
        table: list[str] = []
        for number, line in enumerate(text.splitlines(), start=1):
            header = _HEADER.match(line)
            if header:
                parts = _parts(header.group(2))
                plain = ".".join(parts)
                if header.group(1) == "[[":
                    counts[plain] = counts.get(plain, -1) + 1
                    for sub in [k for k in counts if k.startswith(plain + ".")]:
                        del counts[sub]  # a new element: its own arrays count from 0
                table = self._indexed(parts, counts)
                self.lines.setdefault(".".join(table), number)
                continue
            key = _KEY.match(line)
            if key:
                path = ".".join([*table, *_parts(key.group(1))])
                self.lines.setdefault(path, number)

    @staticmethod
    def _indexed(parts: list[str], counts: Mapping[str, int]) -> list[str]:
        out: list[str] = []
        for i, part in enumerate(parts):
            plain = ".".join(parts[: i + 1])
            out.append(f"{part}[{counts[plain]}]" if plain in counts else part)
        return out

    def __call__(self, path: str) -> int | None:
        """Line of ``path``, or of its nearest ancestor found in the text, or None."""
        while path:
            if path in self.lines:
                return self.lines[path]
            cut = max(path.rfind("."), path.rfind("["))
            path = path[:cut] if cut > 0 else ""
        return None


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text (:func:`legbots_core.inputs.parse_toml`: nested at most 32 levels).

    Raises:
        ExperimentSyntaxError: invalid TOML (with tomllib's line when it gives one) or
            nested too deeply.
    """
    try:
        return inputs.parse_toml(text, source)
    except inputs.InputFileError as e:
        raise ExperimentSyntaxError(source, "", e.reason, e.line) from None


def no_lines(path: str) -> int | None:
    """A locator for data that did not come from a text (always None)."""
    del path
    return None


@dataclass(frozen=True)
class Context:
    """Where errors point: the file name and a line finder for key paths."""

    source: str
    locate: Callable[[str], int | None] = no_lines

    def error(self, cls: type[ExperimentError], key: str, reason: str) -> ExperimentError:
        """An error of class ``cls`` at ``key`` with its line."""
        return cls(self.source, key, reason, self.locate(key))


_TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
               list: "an array", dict: "a table"}


def type_name(value: object) -> str:
    """How a TOML value's type reads in a message (``a string "abc"``)."""
    for t, name in _TYPE_NAMES.items():
        if type(value) is t:
            return f"{name} {value!r}" if t in (bool, int, float, str) else name
    return type(value).__name__


class Table:
    """One TOML table read strictly: unknown keys are rejected on construction.

    Args:
        data: the parsed table.
        path: its key path ("" for the document).
        ctx: error context.
        known: the keys this table may hold.
    """

    def __init__(self, data: Mapping[str, Any], path: str, ctx: Context,
                 known: Collection[str]) -> None:
        self.data, self.path, self.ctx = data, path, ctx
        for key in data:
            if key not in known:
                what = "section" if not path else "key"
                raise ctx.error(UnknownKeyError, self.key(key),
                                f"unknown {what}{suggestion(key, known)}; "
                                f"expected one of: {', '.join(sorted(known))}")

    def key(self, name: str) -> str:
        """The full key path of ``name`` in this table."""
        return f"{self.path}.{name}" if self.path else name

    def error(self, cls: type[ExperimentError], name: str, reason: str) -> ExperimentError:
        """An error about key ``name`` of this table."""
        return self.ctx.error(cls, self.key(name), reason)

    def has(self, name: str) -> bool:
        """Whether the key is present."""
        return name in self.data

    def _typed(self, name: str, types: tuple[type, ...], expected: str) -> Any:
        value = self.data[name]
        if isinstance(value, bool) and bool not in types:
            ok = False
        else:
            ok = isinstance(value, types)
        if not ok:
            raise self.error(WrongTypeError, name, f"expected {expected}, got {type_name(value)}")
        return value

    def table(self, name: str, known: Collection[str], *, required: bool = False) -> Table:
        """The sub-table ``name`` (empty when absent and not required)."""
        if name not in self.data:
            if required:
                what = "table" if self.path else "section"
                raise self.error(MissingKeyError, name, f"missing {what} [{self.key(name)}]")
            return Table({}, self.key(name), self.ctx, known)
        return Table(self._typed(name, (dict,), "a table"), self.key(name), self.ctx, known)

    def mapping(self, name: str) -> dict[str, Any]:
        """The sub-table ``name`` as a plain dict of any keys ({} when absent)."""
        return dict(self._typed(name, (dict,), "a table")) if name in self.data else {}

    def need(self, name: str) -> None:
        """Raise MissingKeyError if ``name`` is absent."""
        if name not in self.data:
            raise self.error(MissingKeyError, name, "missing required key")

    def string(self, name: str, default: str | None = None, *,
               choices: Collection[str] | None = None, pattern: str | None = None,
               hint: str = "") -> str:
        """A string, checked against ``choices`` or a full-match regex ``pattern``."""
        if name not in self.data:
            if default is None:
                self.need(name)
            assert default is not None
            return default
        value: str = self._typed(name, (str,), "a string")
        if choices is not None and value not in choices:
            raise self.error(InvalidValueError, name, f"{value!r} is not one of "
                             f"{', '.join(map(repr, choices))}{suggestion(value, choices)}")
        if pattern is not None and not re.fullmatch(pattern, value):
            raise self.error(InvalidValueError, name, f"{value!r} is not valid: expected {hint}")
        return value

    def opt_string(self, name: str) -> str | None:
        """A string, or None when absent."""
        return self.string(name) if name in self.data else None

    def boolean(self, name: str, default: bool) -> bool:
        """A boolean (``true`` / ``false``)."""
        if name not in self.data:
            return default
        value: bool = self._typed(name, (bool,), "a boolean (true or false)")
        return value

    def integer(self, name: str, default: int | None = None, *, low: int | None = None,
                high: int | None = None) -> int:
        """An integer in [low, high]."""
        if name not in self.data:
            if default is None:
                self.need(name)
            assert default is not None
            return default
        value: int = self._typed(name, (int,), "an integer")
        if (low is not None and value < low) or (high is not None and value > high):
            raise self.error(OutOfRangeError, name, f"{value} is out of range: expected an "
                             f"integer in {interval(low, high)}")
        return value

    def opt_integer(self, name: str, *, low: int | None = None,
                    high: int | None = None) -> int | None:
        """An integer in [low, high], or None when absent."""
        return self.integer(name, low=low, high=high) if name in self.data else None

    def number(self, name: str, default: float | None = None, *, low: float | None = None,
               high: float | None = None, low_open: bool = False,
               high_open: bool = False) -> float:
        """A finite number (integers accepted) in the given interval."""
        if name not in self.data:
            if default is None:
                self.need(name)
            assert default is not None
            return default
        value = self._typed(name, (int, float), "a number")
        return check_range(self, name, as_float(value), low, high, low_open, high_open)

    def opt_number(self, name: str, *, low: float | None = None, high: float | None = None,
                   low_open: bool = False, high_open: bool = False) -> float | None:
        """A finite number in the given interval, or None when absent."""
        if name not in self.data:
            return None
        return self.number(name, low=low, high=high, low_open=low_open, high_open=high_open)

    def array(self, name: str) -> list[Any]:
        """An array (any items)."""
        value: list[Any] = self._typed(name, (list,), "an array")
        return value


def as_float(value: float) -> float:
    """``float(value)``, ±inf for an integer too large for a float (TOML integers are unbounded)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def interval(low: float | None, high: float | None, low_open: bool = False,
             high_open: bool = False) -> str:
    """``[0, 1)``-style text of an interval (∞ for a missing bound)."""
    lo = "-inf" if low is None else f"{low}" if isinstance(low, int) else f"{low:g}"
    hi = "inf" if high is None else f"{high}" if isinstance(high, int) else f"{high:g}"
    left = "(" if low_open or low is None else "["
    right = ")" if high_open or high is None else "]"
    return f"{left}{lo}, {hi}{right}"


def check_range(t: Table, name: str, value: float, low: float | None, high: float | None,
                low_open: bool = False, high_open: bool = False) -> float:
    """Return ``value`` if finite and inside the interval, else raise OutOfRangeError."""
    ok = math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        raise t.error(OutOfRangeError, name, f"{value!r} is out of range: expected a "
                      f"{'finite ' if low is None or high is None else ''}number in "
                      f"{interval(low, high, low_open, high_open)}")
    return value
