"""Allowed ranges of settings, declared once, on the settings dataclasses.

A field declared with :func:`ranged` carries its interval in its metadata. The
dataclass checks its fields with :func:`check_ranges` when it is made (so a setting
out of range cannot be built anywhere), and the experiment reader reads the same
intervals with :func:`ranges` to check a file and say what it expects: the file and
the code cannot disagree about a bound.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Knob:
    ...     gain: float = ranged(1.0, 0.0, 10.0, low_open=True)
    ...     def __post_init__(self) -> None:
    ...         check_ranges(self, "knob")
    >>> ranges(Knob)["gain"].text()
    '(0, 10]'
    >>> Knob(gain=0.0)
    Traceback (most recent call last):
    ...
    legbots_core.ranges.RangeError: knob gain = 0.0 is out of range: expected a number in (0, 10]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from legbots_core.errors import LegbotsError

_KEY = "legbots.range"
_OPTIONAL = "legbots.range.optional"


class RangeError(LegbotsError, ValueError):
    """A setting outside its declared range (a ValueError too, as a bad argument is)."""


@dataclass(frozen=True)
class Range:
    """A closed, open or half-open interval of numbers (None: unbounded on that side).

    Attributes:
        low: smallest allowed value, or None.
        high: largest allowed value, or None.
        low_open: ``low`` itself is excluded.
        high_open: ``high`` itself is excluded.
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: object) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        v = float(value)
        if not math.isfinite(v):
            return False
        if self.low is not None and not (v > self.low if self.low_open else v >= self.low):
            return False
        return self.high is None or (v < self.high if self.high_open else v <= self.high)

    def text(self) -> str:
        """``[0, 1)``-style text (``-inf`` / ``inf`` for a missing bound)."""
        def num(x: float | None, none: str) -> str:
            return none if x is None else f"{x}" if isinstance(x, int) else f"{x:g}"
        left = "(" if self.low_open or self.low is None else "["
        right = ")" if self.high_open or self.high is None else "]"
        return f"{left}{num(self.low, '-inf')}, {num(self.high, 'inf')}{right}"


def ranged(default: Any, low: float | None, high: float | None, *, low_open: bool = False,
           high_open: bool = False, optional: bool = False) -> Any:
    """A dataclass field with ``default`` whose values must lie in the given interval
    (or be None, when ``optional``: the setting is off)."""
    return field(default=default, metadata={_KEY: Range(low, high, low_open, high_open),
                                            _OPTIONAL: optional})


def ranges(cls: type) -> dict[str, Range]:
    """The declared ranges of a dataclass's fields, by field name, in field order."""
    assert is_dataclass(cls)
    return {f.name: f.metadata[_KEY] for f in fields(cls) if _KEY in f.metadata}


def check_ranges(obj: object, label: str) -> None:
    """Raise :class:`RangeError` naming the first field of ``obj`` outside its range.

    Integers stay integers: an ``int`` field given a float is refused too.
    """
    for name, rng in ranges(type(obj)).items():
        value = getattr(obj, name)
        f = next(f for f in fields(obj) if f.name == name)  # type: ignore[arg-type]
        if value is None and f.metadata.get(_OPTIONAL):
            continue
        default = f.default
        wrong_kind = isinstance(default, int) and not isinstance(value, int)
        if wrong_kind or value not in rng:
            kind = "an integer" if isinstance(default, int) else "a number"
            raise RangeError(f"{label} {name} = {value!r} is out of range: expected {kind} "
                             f"in {rng.text()}")
