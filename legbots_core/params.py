"""Parameters: named, bounded, unit-carrying values, and their [0, 1] box.

:class:`Param` is the one parameter type (components, robot files, the gait, the
search); :func:`resolve` the one resolution of a component's or a robot's values.
A :class:`ParamSpace` is an ordered tuple of :class:`Param`. The optimizer works
on the normalized box [0, 1]^d (docs/facts.md, Optimization: "all parameters normalized to
[0, 1]"); the simulation works on named physical values. Validation happens here,
at the edge, never inside the step loop (STYLE rule 12): an unknown name, a missing
value, NaN or a value outside its range raises :class:`ParameterError` naming the
parameter.

Example:
    >>> space = ParamSpace((Param("freq", 2.0, 0.0, 4.0, "Hz", quantum=0.0),))
    >>> space.normalize({"freq": 1.0}).tolist()
    [0.25]
    >>> space.denormalize([0.5])
    {'freq': 2.0}
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from legbots_core.errors import LegbotsError

FloatArray = NDArray[np.float64]


def quantize(value: float, step: float) -> float:
    """``value`` rounded to a whole number of ``step``, half away from zero.

    The one rounding rule of parameters (the paper's cache keys round the same way,
    docs/facts.md, Optimization): component and robot parameters at build time and the
    searched morphology when the optimizer decodes a candidate, each with its own step
    (:meth:`Param.quantize`). ``step`` 0 means continuous: the value is returned
    unchanged (as a float).

    Example:
        >>> quantize(44.5, 1.0), quantize(-44.5, 1.0), quantize(2.24, 0.1), quantize(0.37, 0.0)
        (45.0, -45.0, 2.2, 0.37)
    """
    if step == 0.0:
        return float(value)
    q = math.floor(abs(value) / step + 0.5)
    return round(math.copysign(q * step, value), 9) if q else 0.0


class ParameterError(LegbotsError):
    """A parameter value or name given by the user is not acceptable.

    Attributes:
        parameter: the offending parameter name.
        reason: what is wrong with it.
    """

    def __init__(self, parameter: str, reason: str) -> None:
        super().__init__(f"parameter '{parameter}': {reason}")
        self.parameter = parameter
        self.reason = reason


@dataclass(frozen=True)
class Param:
    """One named, bounded, unit-carrying parameter: the one parameter type.

    Components declare their parameters with it, robot files' ``[params]`` parse into
    it, the controller's gait is a tuple of it, and the optimizer's search spaces
    (:class:`ParamSpace`) are made of it.

    Attributes:
        name: name as written in robot files, gait files and on the command line
            (``Height``, ``lH``).
        default: default value, in ``unit``.
        min: smallest allowed value, in ``unit``.
        max: largest allowed value, in ``unit`` (a robot parameter may have
            ``min == max``: a single value; a searched one has ``min < max``).
        unit: ``mm``, ``deg``, ``count`` (an integer) or ``ratio`` (dimensionless) for
            components and robots (:data:`legbots_core.component.UNITS`); the gait
            also uses ``Hz``, ``rad`` and ``1``.
        doc: one line for listings.
        quantum: the step a value is rounded to before use, in ``unit`` (see
            :func:`quantize` and :attr:`step`): None, the default, means 1 (whole mm,
            whole degrees, integers), and 0 for a ``ratio``; 0 is continuous (the gait
            says so); a manufacturing detail such as a 2.2 mm wall uses 0.1.
    """

    name: str
    default: float
    min: float
    max: float
    unit: str = "mm"
    doc: str = ""
    quantum: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min) and math.isfinite(self.max) and self.min <= self.max):
            raise ValueError(f"parameter {self.name}: bad range [{self.min}, {self.max}]")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"parameter {self.name}: default {self.default} outside "
                             f"[{self.min}, {self.max}]")
        if not self.unit:
            raise ValueError(f"parameter {self.name}: no unit")
        if not self.step >= 0 or (self.unit == "count" and self.step != 1.0):
            raise ValueError(f"parameter {self.name}: bad quantum {self.quantum}")

    @property
    def step(self) -> float:
        """The rounding step actually used (see ``quantum``)."""
        if self.quantum is not None:
            return float(self.quantum)
        return 0.0 if self.unit == "ratio" else 1.0

    def quantize(self, value: float) -> float:
        """``value`` rounded to the parameter's step (:func:`quantize`)."""
        return quantize(value, self.step)

    def check(self, value: float) -> float:
        """Return ``value`` as a float if it lies in [min, max] (as given: not rounded).

        Raises:
            ParameterError: NaN, infinite or out of range.
        """
        v = float(value)
        if not (self.min <= v <= self.max):  # also rejects NaN
            raise ParameterError(
                self.name, f"{value} is outside [{self.min:g}, {self.max:g}] {self.unit}"
            )
        return v

    def resolve(self, raw: object) -> float:
        """``raw`` as a number rounded to the step, if the rounded value lies in
        [min, max] (so 59.6 with max 60 passes).

        Raises:
            ParameterError: not a number, not finite, or out of range after rounding.
        """
        try:
            v = float(raw)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ParameterError(self.name, f"expected a number, got {raw!r}") from None
        if not math.isfinite(v):
            raise ParameterError(self.name, f"expected a finite number, got {raw!r}")
        q = self.quantize(v)
        if not (self.min <= q <= self.max):
            raise ParameterError(self.name, f"{v:g} {self.unit} is outside its range "
                                            f"[{self.min:g}, {self.max:g}]")
        return q


def resolve(params: Sequence[Param], values: Mapping[str, object] | None,
            lookup: Callable[[str], Param]) -> dict[str, float]:
    """Every parameter's value, rounded to its step: ``values`` checked, the rest defaults.

    The one resolution of components' and robots' parameters (what a build and a store
    address see).

    Args:
        params: the parameters, in output order.
        values: name -> value (a subset).
        lookup: the parameter of a name; raises the caller's error for an unknown one.

    Raises:
        ParameterError: a value that is not a number, not finite, or out of range
            (see :meth:`Param.resolve`); whatever ``lookup`` raises.
    """
    out: dict[str, float] = {p.name: p.default for p in params}
    for name, raw in (values or {}).items():
        out[name] = lookup(name).resolve(raw)
    return {p.name: p.quantize(out[p.name]) for p in params}


@dataclass(frozen=True)
class ParamSpace:
    """An ordered set of parameters with a normalized [0, 1]^d view.

    Attributes:
        specs: the parameters, in vector order.
    """

    specs: tuple[Param, ...]

    def __post_init__(self) -> None:
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in {names}")
        for s in self.specs:
            if not s.min < s.max:  # a single value cannot be normalized (nor searched)
                raise ValueError(f"parameter {s.name}: bad range [{s.min}, {s.max}]")

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in vector order."""
        return tuple(s.name for s in self.specs)

    @property
    def dim(self) -> int:
        """Number of parameters d."""
        return len(self.specs)

    def __getitem__(self, name: str) -> Param:
        for s in self.specs:
            if s.name == name:
                return s
        raise self._unknown(name)

    def defaults(self) -> dict[str, float]:
        """Every parameter at its default."""
        return {s.name: s.default for s in self.specs}

    def validate(self, values: Mapping[str, float], *, complete: bool = True) -> dict[str, float]:
        """Check names and ranges; fill the missing values with defaults.

        Args:
            values: name -> value, in each parameter's unit (a subset is fine).
            complete: when False, return only the given names (checked).

        Returns:
            name -> float, in vector order.

        Raises:
            ParameterError: unknown name, non-numeric, NaN or out-of-range value.
        """
        known = set(self.names)
        for name in values:
            if name not in known:
                raise self._unknown(name)
        out: dict[str, float] = {}
        for s in self.specs:
            if s.name in values:
                raw = values[s.name]
                if isinstance(raw, bool) or not isinstance(raw, int | float | np.number):
                    raise ParameterError(s.name, f"{raw!r} is not a number")
                out[s.name] = s.check(float(raw))
            elif complete:
                out[s.name] = s.default
        return out

    def normalize(self, values: Mapping[str, float]) -> FloatArray:
        """Map physical values to the unit box.

        Args:
            values: name -> value (missing names take their defaults).

        Returns:
            (d,) array in [0, 1]: (v − low) / (high − low).
        """
        v = self.validate(values)
        lo, hi = self.bounds()
        return (np.array([v[n] for n in self.names], dtype=np.float64) - lo) / (hi - lo)

    def denormalize(self, u: ArrayLike) -> dict[str, float]:
        """Map a point of the unit box to physical values.

        Args:
            u: (d,) normalized vector, each entry in [0, 1].

        Returns:
            name -> value, low + u·(high − low).

        Raises:
            ParameterError: wrong length, NaN or an entry outside [0, 1] (see
                :meth:`violation` to penalize such candidates instead).
        """
        arr = self._vector(u)
        lo, hi = self.bounds()
        out: dict[str, float] = {}
        for s, ui, lo_i, hi_i in zip(self.specs, arr, lo, hi, strict=True):
            if not (0.0 <= ui <= 1.0):
                raise ParameterError(s.name, f"normalized value {ui} is outside [0, 1]")
            # Clip guards the last ulp so that u = 1 maps exactly onto high.
            out[s.name] = float(min(max(lo_i + ui * (hi_i - lo_i), lo_i), hi_i))
        return out

    def violation(self, u: ArrayLike) -> float:
        """Distance of a normalized vector outside the unit box (L1; 0 inside).

        docs/facts.md: out-of-range candidates were given 1e10 + violation (no simulation).
        NaN entries give ``inf``.
        """
        arr = self._vector(u)
        if np.isnan(arr).any():
            return math.inf
        return float(np.sum(np.maximum(arr - 1.0, 0.0) + np.maximum(-arr, 0.0)))

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """(low, high), each (d,)."""
        lo = np.array([s.min for s in self.specs], dtype=np.float64)
        hi = np.array([s.max for s in self.specs], dtype=np.float64)
        return lo, hi

    def without(self, names: Iterable[str]) -> ParamSpace:
        """The space with some parameters removed (held fixed by the caller).

        Used by the fixed-frequency variant: ``space.without(["freq"])``.

        Raises:
            ParameterError: an unknown name.
        """
        drop = set(names)
        for n in drop:
            self[n]  # raises for an unknown name
        return ParamSpace(tuple(s for s in self.specs if s.name not in drop))

    def _vector(self, u: ArrayLike) -> FloatArray:
        arr = np.asarray(u, dtype=np.float64)
        if arr.shape != (self.dim,):
            raise ParameterError(
                "<vector>", f"expected {self.dim} normalized values, got shape {arr.shape}"
            )
        return arr

    def _unknown(self, name: str) -> ParameterError:
        lower = {n.lower(): n for n in self.names}
        close = difflib.get_close_matches(name.lower(), list(lower), n=1)
        if name.lower() in lower:  # a case slip (lx for lX) beats a closer spelling
            close = [name.lower()]
        hint = f" (did you mean '{lower[close[0]]}'?)" if close else ""
        return ParameterError(name, f"unknown parameter{hint}; known: {', '.join(self.names)}")


def merge_spaces(spaces: Sequence[ParamSpace]) -> ParamSpace:
    """Concatenate spaces (names must stay unique)."""
    return ParamSpace(tuple(s for sp in spaces for s in sp.specs))
