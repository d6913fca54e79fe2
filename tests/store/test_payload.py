"""Payloads: exact zarr round trips, bit-packed booleans, a digest over the exact bytes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zarr
from zarr.codecs import BloscCodec, BloscShuffle
from zarr.core.buffer import Buffer
from zarr.storage import MemoryStore

from components import REGISTRY
from legbots_core.cache import CacheError
from legbots_core.solid import DEFAULT_SETTINGS, compile_component
from store import payload
from store.artifacts import MANIFEST, object_prefix, open_store
from store.parts import get_or_build_part, part_payload

RNG = np.random.default_rng(7)


@pytest.mark.parametrize("shape", [(26, 38, 27), (1, 1, 1), (5,), (3, 0), (0,), ()])
def test_boolean_grids_round_trip_bit_packed(shape: tuple[int, ...]) -> None:
    occ = RNG.random(shape) > 0.6 if shape else np.array(True)
    _, arrays = payload.decode(payload.encode({}, {"occ": occ}))
    assert arrays["occ"].dtype == np.bool_ and arrays["occ"].shape == occ.shape
    np.testing.assert_array_equal(arrays["occ"], occ)


def test_bit_packing_makes_a_grid_at_most_one_eighth_raw() -> None:
    occ = RNG.random((64, 64, 64)) > 0.5  # incompressible noise
    files = payload.encode({}, {"occ": occ})
    chunk = sum(len(v) for k, v in files.items() if k.startswith("occ/c/"))
    assert chunk <= occ.size / 8 * 1.01 + 64


def test_numbers_round_trip_exactly_and_metadata_becomes_json_native() -> None:
    v = RNG.normal(size=(100, 3))
    f = RNG.integers(0, 100, size=(50, 3))
    attrs, arrays = payload.decode(payload.encode(
        {"m": np.float32(0.5), "c": np.arange(3), "n": {"t": (1, 2.5)}}, {"v": v, "f": f}))
    assert attrs == {"m": 0.5, "c": [0, 1, 2], "n": {"t": [1, 2.5]}}
    assert arrays["v"].tobytes() == v.tobytes() and arrays["f"].dtype == f.dtype
    np.testing.assert_array_equal(arrays["f"], f)


def test_encoding_is_deterministic_and_the_digest_sees_every_byte() -> None:
    arrays = {"b": np.arange(5.0), "a": np.ones((2, 2), dtype=bool)}
    one = payload.encode({"x": 1}, arrays)
    two = payload.encode({"x": 1}, dict(reversed(arrays.items())))
    assert one == two
    d = payload.payload_digest(one)
    assert payload.payload_digest(dict(reversed(one.items()))) == d
    for key in one:
        bad = dict(one)
        bad[key] = bad[key][:-1] + bytes([bad[key][-1] ^ 1])
        assert payload.payload_digest(bad) != d, key
    moved = {("z" + k if k == "zarr.json" else k): v for k, v in one.items()}
    assert payload.payload_digest(moved) != d


@pytest.mark.parametrize("attrs,arrays,match", [
    ({"x": float("nan")}, {}, "non-finite"),
    ({"x": object()}, {}, "JSON-native"),
    ({1: 2}, {}, "keys must be strings"),
    ({}, {"../a": np.zeros(2)}, "bad array name"),
    ({}, {"s": np.array(["a"])}, "not numeric"),
])
def test_bad_payloads_are_refused(attrs: dict[Any, Any], arrays: dict[str, Any],
                                  match: str) -> None:
    with pytest.raises(CacheError, match=match):
        payload.encode(attrs, arrays)


def test_an_artifact_on_disk_is_an_ordinary_zarr_group(tmp_path: Path) -> None:
    st = open_store(tmp_path)
    c = get_or_build_part(st, REGISTRY["arm_u"], None, "u", DEFAULT_SETTINGS)
    [e] = list(st.entries())
    m = json.loads((tmp_path / object_prefix(e.address) / MANIFEST).read_text())
    g = zarr.open_group(str(tmp_path / object_prefix(e.address) / m["payload"]), mode="r")
    np.testing.assert_array_equal(g["vertices"][...], c.mesh.vertices)
    assert g.attrs["solid"] == {"name": "u", "kind": "part"}
    assert g.attrs["mass"]["mass_kg"] == c.mass.mass_kg


def test_the_direct_reader_agrees_with_zarr_on_part_payloads() -> None:
    for name in ("xl320", "arm_u"):
        for s in compile_component(REGISTRY[name]).solids:
            attrs, arrays, _ = part_payload(s)
            files = payload.encode(attrs, arrays)
            a1, r1 = payload.decode(files)
            a2, r2 = payload.decode_with_zarr(files)
            assert a1 == a2 and sorted(r1) == sorted(r2) == sorted(arrays)
            for k in r1:
                assert r1[k].dtype == r2[k].dtype and r1[k].shape == r2[k].shape
                np.testing.assert_array_equal(r1[k], r2[k])


def test_other_zarr_layouts_are_read_through_zarr() -> None:
    held: dict[str, Buffer] = {}
    g = zarr.open_group(store=MemoryStore(held), mode="w", attributes={"k": 1})
    data = RNG.random((40, 30))
    a = g.create_array("v", shape=data.shape, dtype="float64", chunks=(16, 16),
                       compressors=BloscCodec(cname="zstd", shuffle=BloscShuffle.bitshuffle))
    a[...] = data
    files = {k: v.to_bytes() for k, v in held.items()}
    attrs, arrays = payload.decode(files)
    assert attrs == {"k": 1}
    np.testing.assert_array_equal(arrays["v"], data)


def test_garbage_is_an_unreadable_payload() -> None:
    files = payload.encode({}, {"v": np.arange(4.0)})
    files["v/c/0"] = b"not zstd"
    with pytest.raises(CacheError, match="unreadable payload"):
        payload.decode(files)
    with pytest.raises(CacheError, match="unreadable payload"):
        payload.decode({"zarr.json": b"{"})


def _same_files(attrs: dict[str, Any], arrays: dict[str, Any]) -> None:
    direct, ref = payload.encode(attrs, arrays), payload.encode_with_zarr(attrs, arrays)
    assert sorted(direct) == sorted(ref)
    for k in ref:
        assert direct[k] == ref[k], k


def test_the_direct_writer_writes_zarrs_exact_bytes_for_part_and_robot_payloads() -> None:
    # The payload digest (and so every manifest) stays what zarr's writer gave.
    for name in ("xl320", "arm_u", "body"):
        for s in compile_component(REGISTRY[name]).solids:
            _same_files(*part_payload(s)[:2])  # type: ignore[arg-type]
    _same_files({"meta": {"x": [1.5, -0.0, 1e300], "s": "é", "n": None}},
                {"array.poses": RNG.random((7, 16)), "urdf": np.frombuffer(b"<robot/>", np.uint8)})


def test_the_direct_writer_matches_zarr_on_edge_layouts() -> None:
    # All-zero chunks are omitted (bit patterns compared: -0.0 is written), one-byte
    # types carry no endianness, empty arrays have no chunk, 0-d arrays go through zarr.
    _same_files({}, {"zeros": np.zeros((4, 4)), "negzero": np.array([[-0.0]]),
                     "ints": np.arange(5, dtype=np.int64), "nogrid": np.zeros((2, 3, 9), bool),
                     "f32": np.ones(3, np.float32), "i16": np.array([-1, 2], np.int16),
                     "flag": np.array(True), "zi": np.zeros(3, np.int32),
                     "empty": np.zeros((0, 3)), "grid": RNG.random((5, 6, 7)) > 0.5})
    _same_files({"x": 1}, {"scalar": np.array(3.0)})
