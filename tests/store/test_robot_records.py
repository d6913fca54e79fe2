"""Compiled robots in the store: one record read on a hit, equal to a fresh compile."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from components import REGISTRY, corpus
from legbots_core.cache import NoCache
from legbots_core.robot import compile_cached, compile_robot, robot_inputs
from legbots_core.robot.urdf import to_urdf
from legbots_core.sim.episode import simulate, task
from store import address as addr
from store import maintenance
from store.artifacts import Store
from store.cache import StoreCache
from tests.store._child import COARSE, ROBOT
from tests.store.conftest import child_env
from tests.store.test_artifacts import flip_byte, payload_keys

SPEC = corpus.load(ROBOT)


@pytest.fixture(scope="module")
def plain():  # type: ignore[no-untyped-def]
    return compile_robot(SPEC, REGISTRY, None, COARSE)


def _same_robot(a, b) -> None:  # type: ignore[no-untyped-def]
    assert (a.name, dict(a.params), a.voxel_pitch_mm) == (b.name, dict(b.params), b.voxel_pitch_mm)
    assert a.links == b.links and a.joints == b.joints  # exact: floats round-trip
    assert a.tips == b.tips and a.legs == b.legs
    assert sorted(a.meshes) == sorted(b.meshes)


def test_a_loaded_robot_equals_a_fresh_compile_and_reads_one_record(store: Store, plain) -> None:  # type: ignore[no-untyped-def]
    address, built = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    _same_robot(built, plain)
    cache = StoreCache(store)  # counters are the store's: compare before and after
    size = next(e.size for e in store.entries("robot"))
    st0 = store.stats()
    again, loaded = compile_cached(SPEC, REGISTRY, cache, None, COARSE)
    assert again == address
    st = store.stats()
    assert (st.hits - st0.hits, st.misses - st0.misses) == (1, 0)
    read = st.bytes_read - st0.bytes_read
    assert size < read < size + 20_000  # the record (and its manifest), no part
    _same_robot(loaded, plain)
    for k, mesh in plain.meshes.items():  # meshes load from their parts on first use
        assert np.array_equal(loaded.meshes[k].vertices, mesh.vertices)
        assert np.array_equal(loaded.meshes[k].faces, mesh.faces)
    assert store.stats().bytes_read > st.bytes_read + size
    rec = StoreCache(store).store.get(address)
    assert rec is not None and len(rec.refs) == len(set(rec.attrs["meta"]["meshes"].values()))
    urdf = np.asarray(rec.arrays["urdf"], dtype=np.uint8).tobytes().decode()
    assert urdf == to_urdf(plain)


def test_a_loaded_robot_walks_bit_identically(store: Store, plain) -> None:  # type: ignore[no-untyped-def]
    compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    _, loaded = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    walk = task("walk", 1.0)
    a, b = simulate(plain, {}, walk, seed=3), simulate(loaded, {}, walk, seed=3)
    assert a.status == b.status
    assert {k: float(v).hex() for k, v in a.terms.items()} == {
        k: float(v).hex() for k, v in b.terms.items()}


def test_robot_addresses_follow_the_rounded_parameters_and_every_input() -> None:
    def address(values=None, spec=SPEC, settings=COARSE) -> str:  # type: ignore[no-untyped-def]
        return addr.robot_address(robot_inputs(spec, REGISTRY, values, settings))

    base = address({"L2": 70})
    assert address({"L2": 70.4}) == address({"L2": 69.6}) == base
    assert address({"L2": 70.6}) != base
    assert address({"A": 10.4}) == address({"A": 10})
    assert address({"A": 10.6}) != address({"A": 10})
    assert address({"L2": 70}, settings=dataclasses.replace(COARSE, voxel_pitch_mm=1.0)) != base
    nodes = list(SPEC.nodes)
    nodes[1] = dataclasses.replace(nodes[1], offset_deg=nodes[1].offset_deg + 1.0)
    assert address({"L2": 70}, spec=dataclasses.replace(SPEC, nodes=tuple(nodes))) != base


def test_a_robot_address_is_the_same_in_another_process() -> None:
    code = ("import json; from components import REGISTRY, corpus; "
            "from legbots_core.robot import robot_inputs; from store import address as a; "
            "from tests.store._child import COARSE; "
            f"print(a.robot_address(robot_inputs(corpus.load({ROBOT!r}), REGISTRY, "
            "{'L2': 80.2}, COARSE)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=child_env({}), check=True, cwd=Path(__file__).parents[2])
    here = addr.robot_address(robot_inputs(SPEC, REGISTRY, {"L2": 80.2}, COARSE))
    assert out.stdout.strip().splitlines()[-1] == here


def test_a_corrupt_robot_record_is_quarantined_and_rebuilt(store: Store, plain) -> None:  # type: ignore[no-untyped-def]
    address, _ = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    group = next(k for k in payload_keys(store, address)
                 if k.endswith(".zarr/zarr.json"))  # the group's attributes: the metadata
    text = json.loads(store.root.read_many([group])[group])
    text["attributes"]["meta"]["links"][0]["mass"]["mass_kg"] *= 2.0
    store.root.write(group, json.dumps(text).encode())
    assert store.verify(address) is not None
    corrupt = store.stats().corrupt
    again, robot = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    assert again == address and store.stats().corrupt == corrupt + 1
    _same_robot(robot, plain)
    assert store.verify(address) is None
    assert len(store.root.children("quarantine")) == 1


def _walk(robot):  # type: ignore[no-untyped-def]
    res = simulate(robot, {}, task("walk", 0.1), seed=3)
    return res.status, {k: float(v).hex() for k, v in res.terms.items()}


def _corrupt_part(store: Store, address: str) -> None:
    """Flip a byte in the middle of the part's first vertex chunk on the root."""
    flip_byte(store, next(k for k in payload_keys(store, address) if "/vertices/c/" in k), at=40)


def test_after_repair_quarantines_a_used_part_the_next_compile_rebuilds_only_it(
        store: Store, plain) -> None:  # type: ignore[no-untyped-def]
    address, first = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    before = _walk(first)
    rec = store.get(address)
    assert rec is not None
    part = rec.refs[0]
    _corrupt_part(store, part)
    problems = maintenance.verify_all(store, repair=True)
    assert [(p.address, p.repaired) for p in problems] == [(part, True), (address, True)]
    assert problems[1].reason.startswith(f"robot {address[:12]} ({ROBOT}) references corrupt "
                                         f"part {part[:12]}")
    assert maintenance.verify_all(store) == []
    st0 = store.stats()
    again, robot = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    st = store.stats()
    assert again == address
    assert st.misses - st0.misses == 2  # the robot record and the one part, nothing else
    assert st.hits - st0.hits > 0  # the intact parts are loaded
    assert store.verify(part) is None and store.verify(address) is None
    assert maintenance.verify_all(store) == []
    _same_robot(robot, plain)
    assert _walk(robot) == before  # bit-identical to the walk before the corruption


def test_a_hit_whose_part_is_gone_rebuilds_the_part_before_any_mesh_is_used(
        store: Store, plain) -> None:  # type: ignore[no-untyped-def]
    address, _ = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    rec = store.get(address)
    assert rec is not None
    key, gone = next(iter(rec.attrs["meta"]["meshes"].items()))
    assert store.quarantine(gone)  # as a read that found it corrupt would have
    st0 = store.stats()
    again, loaded = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    st = store.stats()
    assert again == address
    assert store.verify(gone) is None  # built again and published by the compile itself
    assert (st.incomplete - st0.incomplete, st.misses - st0.misses) == (1, 2)
    assert maintenance.verify_all(store) == []
    assert np.array_equal(loaded.meshes[key].vertices, plain.meshes[key].vertices)
    st1 = store.stats()
    compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    assert (store.stats().hits - st1.hits, store.stats().misses - st1.misses) == (1, 0)


def test_a_corrupt_part_found_when_its_mesh_loads_is_quarantined_and_rebuilt(
        store: Store, plain) -> None:  # type: ignore[no-untyped-def]
    address, _ = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    rec = store.get(address)
    assert rec is not None
    key, part = next(iter(rec.attrs["meta"]["meshes"].items()))
    _corrupt_part(store, part)
    st0 = store.stats()
    _, loaded = compile_cached(SPEC, REGISTRY, StoreCache(store), None, COARSE)
    assert store.stats().hits - st0.hits == 1  # published parts: a hit, no payload read
    assert np.array_equal(loaded.meshes[key].vertices, plain.meshes[key].vertices)
    assert store.stats().corrupt - st0.corrupt == 1
    assert store.verify(part) is None and maintenance.verify_all(store) == []
    assert len(store.root.children("quarantine")) == 1


def test_without_a_store_the_robot_compiles_and_has_no_address(plain) -> None:  # type: ignore[no-untyped-def]
    address, robot = compile_cached(SPEC, REGISTRY, NoCache(), None, COARSE)
    assert address == ""
    _same_robot(robot, plain)
