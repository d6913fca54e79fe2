"""The compile cache: hits load, misses build; one changed parameter rebuilds only its parts."""

from __future__ import annotations

import numpy as np
import pytest

from components import REGISTRY
from legbots_core.cache import CompileCache, NoCache, compile_component_cached
from legbots_core.errors import ComponentError
from legbots_core.solid import CompileSettings, compile_component, compile_solid
from store import address as addr
from store.artifacts import Store
from store.cache import StoreCache
from store.parts import get_or_build_part
from tests.store._child import compile_robot, solid_digest

S = CompileSettings()


def test_store_cache_satisfies_the_core_protocol(local_store: Store) -> None:
    caches: list[CompileCache] = [StoreCache(local_store), NoCache()]
    for cache in caches:
        cb = compile_component_cached(cache, REGISTRY["xl320"], None, S)
        direct = compile_component(REGISTRY["xl320"], None, S)
        assert [solid_digest(s) for s in cb.solids] == [solid_digest(s) for s in direct.solids]
        assert cache.stats().misses == 2


def test_changing_one_parameter_rebuilds_only_that_components_parts(local_store: Store) -> None:
    cache = StoreCache(local_store)
    a1, rec1, first, _ = compile_robot(cache, {"L2": 65})
    n = len(rec1.parts)
    assert (cache.stats().misses, cache.stats().hits) == (n + 1, 0)  # every part, the record
    a_same, _, _, _ = compile_robot(cache, {"L2": 65.4})  # rounds to the same whole mm
    assert a_same == a1
    assert (cache.stats().misses, cache.stats().hits) == (n + 1, 1)  # one record read, no part
    a2, rec2, moved, _ = compile_robot(cache, {"L2": 65.6})  # rounds to 66: another robot
    assert a2 != a1
    changed = set(rec2.parts) - set(rec1.parts)
    kept = set(rec2.parts) & set(rec1.parts)
    # L2 sizes the bottom legs only: their printed leg is rebuilt; the servo and horns the
    # leg component carries are the same bought model, kept (compiled in its own frame)
    assert len(changed) == 1 and len(kept) == n - 1
    (leg,) = changed
    assert local_store.get(leg).key["component"] == "bottom_leg_angle"  # type: ignore[union-attr]
    assert (cache.stats().misses, cache.stats().hits) == (n + 1 + 1 + 1, 1 + n - 1)
    before = {a: solid_digest(s) for a, s in zip(rec1.parts, first, strict=True)}
    after = {a: solid_digest(s) for a, s in zip(rec2.parts, moved, strict=True)}
    assert all(before[a] == after[a] for a in kept)
    assert len(list(local_store.entries("part"))) == n + 1
    assert len(list(local_store.entries("robot"))) == 2


def test_counters_add_up(local_store: Store) -> None:
    arm = REGISTRY["arm_u"]
    get_or_build_part(local_store, arm, {"Height": 60}, "u", S)
    for _ in range(3):
        get_or_build_part(local_store, arm, {"Height": 60}, "u", S)
    st = local_store.stats()
    assert (st.hits, st.misses, st.corrupt) == (3, 1, 0)
    assert st.hit_rate == pytest.approx(0.75)
    size = next(iter(local_store.entries())).size
    assert st.bytes_written > size  # payload + manifest
    assert 3 * size <= st.bytes_read < 4 * size  # every hit; a build is not read back
    d = st.as_dict()
    assert d["hits"] == 3 and d["hit_rate"] == pytest.approx(0.75)


def test_an_unknown_solid_name_is_a_component_error(local_store: Store) -> None:
    with pytest.raises(ComponentError, match="no solid 'wing'"):
        get_or_build_part(local_store, REGISTRY["arm_u"], None, "wing", S)
    assert list(local_store.entries()) == []


def test_a_finer_voxel_pitch_is_a_different_artifact(local_store: Store) -> None:
    arm = REGISTRY["arm_u"]
    coarse = get_or_build_part(local_store, arm, None, "u", S)
    fine = get_or_build_part(local_store, arm, None, "u", CompileSettings(voxel_pitch_mm=0.5))
    assert fine.grid.pitch_mm == 0.5 and coarse.grid.pitch_mm == 1.0
    assert fine.grid.count == pytest.approx(8 * coarse.grid.count, rel=0.2)
    np.testing.assert_allclose(fine.mass.mass_kg, coarse.mass.mass_kg, rtol=1e-6)
    assert local_store.stats().misses == 2


def test_the_content_addressed_hook_has_compile_solids_signature_and_caches(
        local_store: Store) -> None:
    cache = StoreCache(local_store)
    solids = [s for name in ("xl320", "arm_u") for s in REGISTRY[name].build().solids]
    solids.append(REGISTRY["xl320"].build().solids[0])  # the same servo again: a hit
    first = [cache.compile_solid(s, S) for s in solids]
    again = [cache.compile_solid(s, S) for s in solids]
    st = cache.stats()
    assert (st.misses, st.hits) == (3, 2 * len(solids) - 3)
    direct = [compile_solid(s, S) for s in solids]
    assert [solid_digest(c) for c in first] == [solid_digest(c) for c in direct]
    assert [solid_digest(c) for c in again] == [solid_digest(c) for c in direct]


def test_the_content_address_follows_the_quantized_tree() -> None:
    arm = REGISTRY["arm_u"]

    def key_at(h: float, settings: CompileSettings = S) -> str:
        return addr.digest(addr.solid_key(arm.build({"Height": h}).parts[0], settings))

    assert key_at(40.4) == key_at(40) != key_at(40.6)
    assert key_at(40, CompileSettings(voxel_pitch_mm=0.5)) != key_at(40)
    horns = REGISTRY["xl320"].build().models[1]
    assert addr.solid_key(horns, S)["tree"]["mass_kg"] is None  # density-based model
