"""The store as the core's compile cache (:class:`legbots_core.cache.CompileCache`)."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

from legbots_core.cache import CacheStats, RobotRecord
from legbots_core.component import Component, Solid
from legbots_core.solid import CompiledSolid, CompileSettings
from store import address as addr
from store.artifacts import Store
from store.parts import (
    PartMemory,
    get_or_build_solid,
    robot_from,
    robot_payload,
    stored_part,
)

log = logging.getLogger("legbots.store")


class StoreCache:
    """Compile parts and robots through a :class:`~store.artifacts.Store`.

    Args:
        store: where artifacts live; its counters are this cache's counters.
        part_bytes: hold the parts read or built in memory, up to this many bytes of
            their arrays (:class:`~store.parts.PartMemory`; 0: read every part from
            the store each time). A held part counts as a hit.
    """

    def __init__(self, store: Store, part_bytes: int = 0) -> None:
        self.store = store
        self.memory = PartMemory(part_bytes) if part_bytes > 0 else None

    def solid_address(self, component: Component, values: Mapping[str, float] | None,
                      solid: Solid, settings: CompileSettings) -> str:
        """See :func:`store.address.solid_address`."""
        return addr.solid_address(component, values, solid, settings)

    def solid(self, component: Component, values: Mapping[str, float] | None, solid: Solid,
              settings: CompileSettings) -> CompiledSolid:
        """``solid`` compiled: hit -> load, miss -> compile and put (see
        :func:`store.parts.get_or_build_solid`)."""
        return get_or_build_solid(self.store, component, values, solid, settings, self.memory)

    def compile_solid(self, solid: Solid, settings: CompileSettings) -> CompiledSolid:
        """``compile_solid`` through the store, addressed by the solid's content.

        Has the signature of :func:`legbots_core.solid.compile_solid`, for hooks
        that pass a solid without its component (see :func:`store.address.solid_key`).
        """
        return get_or_build_solid(self.store, None, None, solid, settings, self.memory)

    def part(self, address: str) -> CompiledSolid | None:
        """The part at ``address`` (verified when read; see :func:`store.parts.stored_part`);
        None if absent or corrupt (quarantined).

        Raises:
            CacheError: a malformed address or an artifact of another kind.
        """
        return stored_part(self.store, address, self.memory)

    def robot(self, key: Mapping[str, Any],
              build: Callable[[], RobotRecord]) -> tuple[str, RobotRecord]:
        """The robot of ``key``: hit -> load, miss -> ``build()`` and put.

        A hit checks that every part the record references is published (one
        manifest existence check each, no payload read; a part that exists but
        is corrupt is found, quarantined and rebuilt when its mesh is loaded).
        A record with missing parts (quarantined by ``store verify --repair`` or
        on a read, deleted by hand) counts as incomplete and as a miss:
        ``build()`` compiles the robot again through :meth:`solid`, which
        rebuilds the missing parts and loads the others.
        """
        k = addr.robot_key(key)
        a = addr.digest(k)
        art = self.store.get(a)
        if art is not None:
            missing = [r for r in art.refs if not self.store.contains(r)]
            if not missing:
                self.store.count(hits=1)
                return a, robot_from(art)
            self.store.count(incomplete=1)
            log.warning("robot %s references %d missing part(s) (%s): compiling it again",
                        a[:12], len(missing), ", ".join(m[:12] for m in missing))
        art = self.store.build_and_put(a, "robot", k, lambda: robot_payload(build()))
        return a, robot_from(art)

    def stats(self) -> CacheStats:
        """The store's counters."""
        return self.store.stats()
