"""Components: parametric functions that yield parts, models, anchors and tips.

A component (paper §3.1, Fig. 1) is a function of typed parameters returning
**parts** (printed, mass from density), **models** (bought items such as the
XL-320 servo, with a fixed total mass spread over their volume) and the
**markers** (anchors and tips) found in their CSG trees. Parameters are
validated against their ranges and quantized before the build — lengths to
whole mm, angles to whole degrees, counts to integers — so that every build,
and later every store address, sees the same rounded values (docs/facts.md,
Optimization).

The library itself lives in the ``components`` package; the core receives a
registry (a plain name -> :class:`Component` mapping) as an argument.
"""

from __future__ import annotations

import difflib
import hashlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Literal

from legbots_core.errors import ComponentError, GeometryError
from legbots_core.geometry import csg
from legbots_core.geometry.massprops import PLA_DENSITY_KG_M3
from legbots_core.params import Param, ParameterError, resolve

Unit = Literal["mm", "deg", "count", "ratio"]
UNITS: tuple[Unit, ...] = ("mm", "deg", "count", "ratio")
"""The units of component and robot parameters (:class:`~legbots_core.params.Param`)."""

__all__ = ["UNITS", "Build", "BuildFn", "Component", "Model", "Param", "Part", "Registry",
           "Solid", "Unit", "lookup"]


@dataclass(frozen=True)
class Part:
    """A printed part.

    Attributes:
        name: part name, unique in its component (``plate``, ``u``).
        shape: CSG tree in the component frame, mm.
        density_kg_m3: material density (PLA-like 1250 by default).
        follows: name of the anchor whose moving side carries this solid (a
            servo horn turns with the shaft), ``None`` for the component body.
    """

    name: str
    shape: csg.Node
    density_kg_m3: float = PLA_DENSITY_KG_M3
    follows: str | None = None


@dataclass(frozen=True)
class Model:
    """A bought item with a known mass (for example an XL-320 servo).

    Attributes:
        name: model name, unique in its component.
        shape: CSG tree in the component frame, mm.
        mass_kg: total mass spread evenly over the inside voxels; ``None``
            means ``density_kg_m3`` × volume.
        density_kg_m3: used when ``mass_kg`` is ``None``.
        sku: what to buy (bill of materials).
        follows: as for :class:`Part`.
    """

    name: str
    shape: csg.Node
    mass_kg: float | None
    density_kg_m3: float = PLA_DENSITY_KG_M3
    sku: str = ""
    follows: str | None = None


Solid = Part | Model


@dataclass(frozen=True)
class Build:
    """What a component yields for one set of parameter values.

    Attributes:
        component: the component's name.
        params: the quantized parameter values used.
        parts: printed parts.
        models: bought models.
        extra_markers: anchors and tips that belong to no solid (optional).
    """

    component: str
    params: Mapping[str, float]
    parts: tuple[Part, ...] = ()
    models: tuple[Model, ...] = ()
    extra_markers: csg.Node | None = None

    @property
    def solids(self) -> tuple[Solid, ...]:
        """Parts then models."""
        return (*self.parts, *self.models)

    def markers(self) -> list[csg.MarkerFrame]:
        """Every anchor and tip in the solids and the extra markers, in order."""
        trees = [s.shape for s in self.solids]
        if self.extra_markers is not None:
            trees.append(self.extra_markers)
        return [mk for t in trees for mk in csg.markers(t)]

    def anchors(self) -> list[csg.MarkerFrame]:
        """The anchors."""
        return [m for m in self.markers() if m.kind == "anchor"]

    def tips(self) -> list[csg.MarkerFrame]:
        """The tips."""
        return [m for m in self.markers() if m.kind == "tip"]

    def assembly(self) -> csg.Node:
        """All solids as one CSG union."""
        return csg.union(*(s.shape for s in self.solids))


BuildFn = Callable[[Mapping[str, float]], Build]


@dataclass(frozen=True)
class Component:
    """A parametric component: typed parameters and a build function.

    Attributes:
        name: registry name (``arm_u``).
        params: the parameters, in display order.
        build_fn: quantized parameters -> :class:`Build`.
        doc: one line for listings.
    """

    name: str
    params: tuple[Param, ...]
    build_fn: BuildFn = field(compare=False)
    doc: str = ""

    def __post_init__(self) -> None:
        for p in self.params:
            if p.unit not in UNITS:
                raise ValueError(f"parameter {p.name}: unknown unit {p.unit!r}")

    def param(self, name: str) -> Param:
        """The parameter called ``name``.

        Raises:
            ComponentError: no such parameter (the message lists the valid ones).
        """
        for p in self.params:
            if p.name == name:
                return p
        valid = ", ".join(p.name for p in self.params) or "none"
        raise ComponentError(self.name, f"unknown parameter (valid: {valid})", name)

    def defaults(self) -> dict[str, float]:
        """Every parameter at its default."""
        return {p.name: p.default for p in self.params}

    def resolve(self, values: Mapping[str, float] | None = None) -> dict[str, float]:
        """Validate ``values`` against the parameters and quantize the full set
        (:func:`legbots_core.params.resolve`).

        Raises:
            ComponentError: unknown parameter, non-finite value, or a value outside
                its range (checked after rounding, so 59.6 with max 60 passes).
        """
        try:
            return resolve(self.params, values, self.param)
        except ParameterError as e:
            raise ComponentError(self.name, e.reason, e.parameter) from None

    def build(self, values: Mapping[str, float] | None = None) -> Build:
        """Resolve ``values`` and run the build function.

        Raises:
            ComponentError: bad parameters, or the build yields no solid or invalid geometry.
        """
        resolved = self.resolve(values)
        try:
            b = self.build_fn(resolved)
        except GeometryError as e:
            raise ComponentError(self.name, f"{e}{self.blame(resolved)}") from e
        if not b.solids:
            raise ComponentError(self.name,
                                 f"the build yields no part or model{self.blame(resolved)}")
        return b

    def blame(self, resolved: Mapping[str, float]) -> str:
        """A suffix naming the parameters moved from their defaults (the likely culprits)."""
        moved = [f"{p.name}={resolved[p.name]:g}" for p in self.params
                 if resolved[p.name] != p.quantize(p.default)]
        return f" (parameters changed from defaults: {', '.join(moved)})" if moved else ""

    def source_digest(self) -> str:
        """sha256 of the sources that build this component.

        The module defining the build function and, transitively, every module of
        the same top-level package it uses (``arm_u`` uses ``xl320``'s horn
        cheek): editing any of them changes the component's store addresses.
        """
        cached = _DIGESTS.get(id(self.build_fn))
        if cached is not None:
            return cached
        _DIGESTS[id(self.build_fn)] = digest = self._digest()
        return digest

    def _digest(self) -> str:
        root = inspect.getmodule(self.build_fn)
        if root is None:
            return hashlib.sha256(inspect.getsource(self.build_fn).encode()).hexdigest()
        package = root.__name__.split(".")[0]
        seen: dict[str, ModuleType] = {}
        todo = [root]
        while todo:
            mod = todo.pop()
            if mod.__name__ in seen:
                continue
            seen[mod.__name__] = mod
            for value in vars(mod).values():
                dep = value if isinstance(value, ModuleType) else inspect.getmodule(value)
                if (dep is not None and dep.__name__.split(".")[0] == package
                        and dep.__name__ not in seen and hasattr(dep, "__file__")):
                    todo.append(dep)
        h = hashlib.sha256()
        for name in sorted(seen):
            h.update(name.encode())
            h.update(inspect.getsource(seen[name]).encode())
        return h.hexdigest()


_DIGESTS: dict[int, str] = {}
"""Source digests by build function (sources do not change while a process runs)."""

Registry = Mapping[str, Component]


def lookup(registry: Registry, name: str) -> Component:
    """``registry[name]`` with a helpful error.

    Raises:
        ComponentError: unknown name (the message suggests close matches).
    """
    if name in registry:
        return registry[name]
    close = difflib.get_close_matches(name, list(registry), n=3)
    known = ", ".join(sorted(registry))
    hint = f"; did you mean {', '.join(close)}?" if close else f"; known: {known}"
    raise ComponentError(name, f"no such component{hint}")
