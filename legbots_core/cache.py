"""The compile cache as the core sees it: a small protocol the store implements.

The core never imports the store (DESIGN, dependency inversion). Code that
compiles parts or robots takes a :class:`CompileCache` argument; the store's
``store.cache.StoreCache`` satisfies it with content-addressed artifacts, and
:class:`NoCache` (here) compiles every time, for tests and one-off commands.

A **part** is one solid of one component build, compiled
(:class:`~legbots_core.solid.CompiledSolid`). A **robot** is a :class:`RobotRecord`
of JSON-native metadata, named numeric arrays, URDF text and the addresses of the
parts it references; :mod:`legbots_core.robot.record` turns compiled robots into
records and back.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from legbots_core.component import Component, Solid
from legbots_core.errors import ComponentError, GeometryError, LegbotsError
from legbots_core.solid import CompiledBuild, CompiledSolid, CompileSettings, compile_solid


class CacheError(LegbotsError):
    """A cache or store request that cannot be served (bad address, bad root, bad record)."""


@dataclass(frozen=True)
class CacheStats:
    """Counters of one cache, for metrics.

    Attributes:
        hits: lookups served from the store.
        misses: lookups that had to build.
        corrupt: artifacts found corrupt or partial (quarantined, then rebuilt).
        incomplete: robot records found referencing parts that are not in the store
            (counted as misses too: the robot is compiled again, which rebuilds
            only the missing parts).
        bytes_read: payload bytes read from the store.
        bytes_written: payload bytes written to the store.
        build_s: wall time spent building on misses, s.
    """

    hits: int = 0
    misses: int = 0
    corrupt: int = 0
    incomplete: int = 0
    bytes_read: int = 0
    bytes_written: int = 0
    build_s: float = 0.0

    @property
    def hit_rate(self) -> float:
        """hits / (hits + misses), 0 when nothing was looked up."""
        n = self.hits + self.misses
        return self.hits / n if n else 0.0

    def as_dict(self) -> dict[str, float]:
        """JSON-native view (for metrics and ledgers)."""
        return {"hits": self.hits, "misses": self.misses, "corrupt": self.corrupt,
                "incomplete": self.incomplete, "bytes_read": self.bytes_read,
                "bytes_written": self.bytes_written, "build_s": self.build_s,
                "hit_rate": self.hit_rate}


@dataclass(frozen=True, eq=False)
class RobotRecord:
    """A compiled robot as plain data (the robot compiler fills it).

    Attributes:
        meta: JSON-native metadata (links, joints, inertials, tips, legs...):
            str/int/float/bool/None, lists and string-keyed dicts only.
        arrays: named numeric arrays of any shape (for example ``(n, 4, 4)``
            link poses in mm); names are ``[A-Za-z0-9_.-]`` words.
        urdf: the URDF document text.
        parts: addresses of the part artifacts the robot references.
    """

    meta: Mapping[str, Any]
    arrays: Mapping[str, NDArray[Any]] = field(default_factory=dict)
    urdf: str = ""
    parts: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "meta", MappingProxyType(dict(self.meta)))
        object.__setattr__(self, "arrays",
                           MappingProxyType({k: np.asarray(v) for k, v in self.arrays.items()}))
        object.__setattr__(self, "parts", tuple(self.parts))


class CompileCache(Protocol):
    """What the core needs from a compile cache."""

    def solid_address(self, component: Component, values: Mapping[str, float] | None,
                      solid: Solid, settings: CompileSettings) -> str:
        """The content address :meth:`solid` stores ``solid`` under (no I/O)."""
        ...

    def solid(self, component: Component, values: Mapping[str, float] | None, solid: Solid,
              settings: CompileSettings) -> CompiledSolid:
        """``solid`` (of ``component`` built at ``values``) compiled: hit -> load, miss -> build."""
        ...

    def part(self, address: str) -> CompiledSolid | None:
        """The compiled solid stored at ``address``; None if absent or found corrupt."""
        ...

    def robot(self, key: Mapping[str, Any],
              build: Callable[[], RobotRecord]) -> tuple[str, RobotRecord]:
        """The robot identified by the JSON-native ``key``: (address, record).

        A hit must be complete: a stored record some of whose parts are not in
        the store (quarantined, deleted) is a miss, so ``build()`` runs and its
        :meth:`solid` calls rebuild the missing parts.
        """
        ...

    def stats(self) -> CacheStats:
        """A snapshot of the counters."""
        ...


class NoCache:
    """A cache that stores nothing: every request builds (addresses are unavailable)."""

    def __init__(self) -> None:
        self._misses = 0

    def solid_address(self, component: Component, values: Mapping[str, float] | None,
                      solid: Solid, settings: CompileSettings) -> str:
        """Always raises: addresses are computed by the store.

        Raises:
            CacheError: always.
        """
        raise CacheError("no store configured: part addresses are unavailable")

    def solid(self, component: Component, values: Mapping[str, float] | None, solid: Solid,
              settings: CompileSettings) -> CompiledSolid:
        """``compile_solid(solid, settings)``."""
        self._misses += 1
        return compile_solid(solid, settings)

    def part(self, address: str) -> CompiledSolid | None:
        """None: nothing is stored."""
        return None

    def robot(self, key: Mapping[str, Any],
              build: Callable[[], RobotRecord]) -> tuple[str, RobotRecord]:
        """``("", build())``: no address without a store."""
        self._misses += 1
        return "", build()

    def stats(self) -> CacheStats:
        """Misses only."""
        return CacheStats(misses=self._misses)


def compile_component_cached(cache: CompileCache, component: Component,
                             values: Mapping[str, float] | None,
                             settings: CompileSettings) -> CompiledBuild:
    """Build ``component`` at ``values`` and get each solid through ``cache``.

    The CSG build itself is cheap and always runs (its anchors and tips are
    needed); the expensive per-solid compile is what the cache saves.

    Raises:
        ComponentError: bad parameters or bad geometry; the message names the
            component, the solid and the parameters moved from their defaults.
    """
    b = component.build(values)
    params = dict(b.params)
    out = []
    for s in b.solids:
        try:
            out.append(cache.solid(component, params, s, settings))
        except GeometryError as e:  # as compile_component: name the solid and the culprits
            raise ComponentError(component.name,
                                 f"{s.name}: {e}{component.blame(b.params)}") from e
    return CompiledBuild(b, tuple(out))
