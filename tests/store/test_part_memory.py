"""An evaluator's part memory: a part it has read or built is not read again, gives the
same robot bytes, follows the store's deletions and quarantines, and keeps to its bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from components import REGISTRY
from legbots_core.solid import CompileSettings
from store.artifacts import Store, open_store
from store.cache import StoreCache
from store.parts import PartMemory, get_robot, stored_part
from tests.store._child import compile_robot, solid_digest

S = CompileSettings()
BIG = 1 << 30


def _payload(store: Store, address: str) -> tuple[object, dict[str, bytes]]:
    art = store.get(address)
    assert art is not None
    return art.attrs, {k: v.tobytes() for k, v in art.arrays.items()}


def test_a_new_robot_of_held_parts_reads_none_and_is_the_same_bytes(tmp_path: Path) -> None:
    held_store, plain_store = open_store(tmp_path / "held"), open_store(tmp_path / "plain")
    held, plain = StoreCache(held_store, BIG), StoreCache(plain_store)
    for cache in (held, plain):
        compile_robot(cache, {"L2": 65, "BODY": 30})
        compile_robot(cache, {"L2": 70, "BODY": 40})
    before = held_store.stats()
    # L2 from the first robot, BODY from the second: every part was built, the robot is new
    a_held, rec, _, robot_held = compile_robot(held, {"L2": 65, "BODY": 40})
    a_plain, _, _, robot_plain = compile_robot(plain, {"L2": 65, "BODY": 40})
    after = held_store.stats()
    assert a_held == a_plain
    assert _payload(held_store, a_held) == _payload(plain_store, a_plain)
    assert after.misses - before.misses == 1  # the robot record only
    assert after.hits - before.hits == len(rec.parts)  # each held part counts as a hit
    # no part read: compile_robot's own read of the new record is all (its parts come
    # from memory, and a record put is not read back)
    record_size = next(e.size for e in held_store.entries("robot") if e.address == a_held)
    assert after.bytes_read - before.bytes_read < 3 * record_size
    assert [m.mass for m in robot_held.links] == [m.mass for m in robot_plain.links]


def test_held_parts_are_read_only_and_are_the_stored_ones(local_store: Store) -> None:
    cache = StoreCache(local_store, BIG)
    _, rec, solids, _ = compile_robot(cache)
    assert cache.memory is not None and len(cache.memory) == len(rec.parts)
    for address, part in zip(rec.parts, solids, strict=True):
        assert cache.part(address) is part  # the held object, not a new read
        assert not part.mesh.vertices.flags.writeable
        assert not part.grid.occupancy.flags.writeable
        fresh = stored_part(local_store, address)  # read and verified, no memory
        assert fresh is not None and solid_digest(fresh) == solid_digest(part)
        with pytest.raises(ValueError, match="read-only"):
            part.mesh.vertices[0, 0] = 0.0


@pytest.mark.parametrize("how", ["delete", "quarantine"])
def test_a_part_gone_from_the_store_is_built_again_not_served(local_store: Store,
                                                            how: str) -> None:
    cache = StoreCache(local_store, BIG)
    _, rec, solids, _ = compile_robot(cache, {"L2": 65})
    leg = next(a for a in rec.parts
               if local_store.get(a).key.get("component") == "bottom_leg_angle")  # type: ignore[union-attr]
    digest = solid_digest(solids[rec.parts.index(leg)])
    getattr(local_store, how)(leg)
    assert not local_store.contains(leg)
    assert cache.part(leg) is None  # held, but the store no longer lists it
    assert cache.memory is not None and len(cache.memory) == len(rec.parts) - 1
    # a new robot that uses the leg builds it again, so its record references a stored part
    a2, rec2, solids2, _ = compile_robot(cache, {"L2": 65, "BODY": 30})
    assert leg in rec2.parts and local_store.contains(leg)
    assert solid_digest(solids2[rec2.parts.index(leg)]) == digest
    assert all(local_store.contains(p) for p in rec2.parts)
    assert get_robot(local_store, a2) is not None


def test_the_bound_drops_the_least_recently_used(local_store: Store) -> None:
    arm = REGISTRY["arm_u"]
    cache = StoreCache(local_store, BIG)
    parts = [cache.solid(arm, {"Height": h}, arm.build({"Height": h}).solids[0], S)
             for h in (40, 50, 60)]
    sizes = [p.mesh.vertices.nbytes + p.mesh.faces.nbytes + p.grid.occupancy.nbytes
             for p in parts]
    addresses = [cache.solid_address(arm, {"Height": h}, arm.build({"Height": h}).solids[0], S)
                 for h in (40, 50, 60)]
    memory = PartMemory(sizes[0] + sizes[1] + sizes[2] - 1)  # one too few for all three
    for a, p in zip(addresses, parts, strict=True):
        memory.put(a, p)
    assert len(memory) == 2 and memory.nbytes == sizes[1] + sizes[2]
    assert memory.get(local_store, addresses[0]) is None  # the oldest went
    assert memory.get(local_store, addresses[1]) is parts[1]  # now the most recent
    memory.put(addresses[0], parts[0])
    assert memory.get(local_store, addresses[2]) is None  # the least recently used went
    assert memory.get(local_store, addresses[1]) is parts[1]
    memory.forget(addresses[1])
    assert len(memory) == 1 and memory.nbytes == sizes[0]
    tiny = PartMemory(1)  # smaller than any part: it keeps the last one alone
    tiny.put(addresses[0], parts[0])
    tiny.put(addresses[1], parts[1])
    assert len(tiny) == 1 and tiny.get(local_store, addresses[1]) is parts[1]
    np.testing.assert_array_equal(parts[1].mesh.vertices,
                                  stored_part(local_store, addresses[1]).mesh.vertices)  # type: ignore[union-attr]
