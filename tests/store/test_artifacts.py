"""Artifacts on every kind of root: exact round trips, counters, corruption caught and rebuilt."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from components import REGISTRY
from legbots_core.cache import CacheError, RobotRecord
from legbots_core.solid import CompiledSolid, CompileSettings, compile_component
from store import address as addr
from store import maintenance
from store.artifacts import MANIFEST, Store, object_prefix
from store.parts import get_or_build_part, get_robot, put_robot

ARM = REGISTRY["arm_u"]
S = CompileSettings()


def assert_same_solid(a: CompiledSolid, b: CompiledSolid) -> None:
    assert (a.name, a.kind) == (b.name, b.kind)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    np.testing.assert_array_equal(a.grid.occupancy, b.grid.occupancy)
    np.testing.assert_array_equal(a.grid.origin_mm, b.grid.origin_mm)
    assert a.grid.pitch_mm == b.grid.pitch_mm
    assert a.mass == b.mass
    assert a.collisions == b.collisions


def payload_keys(store: Store, address: str) -> list[str]:
    m = json.loads(store.root.read_many([f"{object_prefix(address)}/{MANIFEST}"])[
        f"{object_prefix(address)}/{MANIFEST}"])
    return [f"{object_prefix(address)}/{m['payload']}/{k}" for k in sorted(m["files"])]


def flip_byte(store: Store, key: str, at: int = -1) -> None:
    data = bytearray(store.root.read_many([key])[key])
    data[at] ^= 0x01
    store.root.write(key, bytes(data))


def test_a_part_round_trips_exactly_and_the_second_call_is_a_hit(store: Store) -> None:
    direct = compile_component(ARM, {"Height": 30}).solids[0]
    built = get_or_build_part(store, ARM, {"Height": 30}, "u", S)
    st = store.stats()
    assert (st.hits, st.misses) == (0, 1)
    assert st.bytes_written > 1000 and st.build_s > 0
    loaded = get_or_build_part(store, ARM, {"Height": 30.3}, "u", S)  # same whole mm
    st2 = store.stats()
    assert (st2.hits, st2.misses) == (1, 1)
    assert st2.bytes_read > st.bytes_read
    assert_same_solid(direct, built)
    assert_same_solid(direct, loaded)
    [entry] = list(store.entries())
    assert entry.kind == "part" and entry.address == addr.part_address(ARM, {"Height": 30}, "u", S)


def test_publishing_an_existing_address_writes_nothing(store: Store) -> None:
    a = "ab" * 32
    assert store.put(a, "part", {"k": 1}, {"x": 1}, {"v": np.arange(3)})
    written = store.stats().bytes_written
    assert not store.put(a, "part", {"k": 1}, {"x": 2}, {"v": np.arange(4)})
    assert store.stats().bytes_written == written
    art = store.get(a)
    assert art is not None and art.attrs == {"x": 1}
    np.testing.assert_array_equal(art.arrays["v"], np.arange(3))


@pytest.mark.parametrize("which", ["chunk", "array metadata", "manifest"])
def test_a_flipped_byte_is_caught_by_verify_and_the_next_read_rebuilds(
        store: Store, which: str, caplog: pytest.LogCaptureFixture) -> None:
    good = get_or_build_part(store, ARM, None, "u", S)
    a = addr.part_address(ARM, None, "u", S)
    keys = payload_keys(store, a)
    if which == "chunk":
        flip_byte(store, next(k for k in keys if "/occupancy/c/" in k), at=len(b"\x28\xb5") + 3)
    elif which == "array metadata":
        flip_byte(store, next(k for k in keys if k.endswith("vertices/zarr.json")), at=20)
    else:
        flip_byte(store, f"{object_prefix(a)}/{MANIFEST}", at=-30)
    reason = store.verify(a)
    assert reason is not None and a in reason
    problems = maintenance.verify_all(store)
    assert [p.address for p in problems] == [a]
    with caplog.at_level(logging.WARNING, logger="legbots.store"):
        again = get_or_build_part(store, ARM, None, "u", S)
    assert "corrupt artifact quarantined" in caplog.text
    st = store.stats()
    assert (st.corrupt, st.misses, st.hits) == (1, 2, 0)
    assert_same_solid(good, again)
    assert store.verify(a) is None
    assert len(store.root.children("quarantine")) == 1
    assert get_or_build_part(store, ARM, None, "u", S) is not None
    assert store.stats().hits == 1


def test_a_missing_payload_file_is_a_corrupt_artifact(store: Store) -> None:
    get_or_build_part(store, ARM, None, "u", S)
    a = addr.part_address(ARM, None, "u", S)
    store.root.remove(payload_keys(store, a)[0])
    assert "missing" in (store.verify(a) or "")
    assert store.get(a) is None
    assert not store.contains(a)


def test_a_payload_without_its_manifest_is_invisible(store: Store) -> None:
    a = "cd" * 32
    store.root.write(f"{object_prefix(a)}/p0.zarr/zarr.json", b"{}")
    assert not store.contains(a)
    assert store.get(a) is None
    assert list(store.entries()) == []
    assert store.stats().corrupt == 0


def test_a_robot_record_round_trips_with_its_part_references(store: Store) -> None:
    part = "12" * 32
    rec = RobotRecord({"links": ["base", "leg1"], "legs": 4, "mass_kg": 0.25, "tips": None},
                      {"poses": np.eye(4)[None].repeat(3, axis=0), "flags": np.array([1, 0, 1],
                                                                                      dtype=bool)},
                      "<robot name='r'>\n  <link name='base'/>\n</robot>\n", (part,))
    key = {"robot": "r01", "params": {"L1": 40.0}, "parts": [part]}
    a = put_robot(store, key, rec)
    assert a == addr.robot_address(key)
    assert put_robot(store, key, rec) == a  # idempotent
    back = get_robot(store, a)
    assert back is not None
    assert dict(back.meta) == dict(rec.meta) and back.urdf == rec.urdf and back.parts == (part,)
    assert set(back.arrays) == {"poses", "flags"}
    np.testing.assert_array_equal(back.arrays["poses"], rec.arrays["poses"])
    assert back.arrays["flags"].dtype == np.bool_
    [e] = list(store.entries("robot"))
    assert e.refs == (part,)
    assert list(store.entries("part")) == []


def test_robot_records_reject_bad_part_addresses_and_kinds(local_store: Store) -> None:
    with pytest.raises(CacheError, match="invalid address"):
        put_robot(local_store, {"r": 1}, RobotRecord({}, parts=("../../etc",)))
    get_or_build_part(local_store, ARM, None, "u", S)
    with pytest.raises(CacheError, match="not a robot"):
        get_robot(local_store, addr.part_address(ARM, None, "u", S))
    with pytest.raises(CacheError, match="unknown artifact kind"):
        local_store.put("ef" * 32, "../x", {}, {}, {})
    with pytest.raises(CacheError, match="JSON-native"):
        put_robot(local_store, {"r": 2}, RobotRecord({"x": object()}))


def test_local_debris_without_a_manifest_is_moved_aside_on_publish(local_store: Store) -> None:
    a = addr.part_address(ARM, None, "u", S)
    get_or_build_part(local_store, ARM, None, "u", S)
    assert local_store.root.local is not None
    (local_store.root.local / object_prefix(a) / MANIFEST).unlink()  # by hand
    assert local_store.get(a) is None
    again = get_or_build_part(local_store, ARM, None, "u", S)
    assert again.name == "u" and local_store.verify(a) is None
    assert [n for n in local_store.root.children("quarantine") if ".debris." in n]


def test_a_build_returns_exactly_what_reading_it_back_gives(store: Store) -> None:
    # build_and_put decodes the bytes it wrote instead of reading them back.
    rng = np.random.default_rng(3)
    arrays = {"v": rng.random((9, 3)), "f": np.arange(12, dtype=np.int64).reshape(4, 3),
              "occ": rng.random((3, 5, 11)) > 0.4, "z": np.zeros((2, 2))}
    attrs = {"mass": {"kg": 0.1, "com": (1.0, -0.0, 1e-300)}, "name": "x", "n": 3}
    key = {"component": "k", "params": {"L": 40.0}}
    a = addr.digest(key)
    built = store.build_and_put(a, "part", key, lambda: (attrs, arrays, ()))
    read = store.get(a)
    assert read is not None
    assert (built.address, built.kind, built.key, built.attrs, built.refs, built.size) == (
        read.address, read.kind, read.key, read.attrs, read.refs, read.size)
    assert sorted(built.arrays) == sorted(read.arrays) == sorted(arrays)
    for k, v in read.arrays.items():
        b = built.arrays[k]
        assert b.dtype == v.dtype and b.shape == v.shape and b.tobytes() == v.tobytes(), k
    # A second builder of the same address publishes nothing and reads the stored one.
    again = store.build_and_put(a, "part", key, lambda: (attrs, {"v": np.ones(2)}, ()))
    assert sorted(again.arrays) == sorted(arrays)
