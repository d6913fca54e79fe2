"""Addresses: canonical, quantized, identical across processes, validated before any path."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import pytest

from components import REGISTRY
from legbots_core.cache import CacheError
from legbots_core.errors import ComponentError
from legbots_core.geometry.mesh import MeshSettings
from legbots_core.solid import CompileSettings, compile_digest
from store import address as addr
from store.artifacts import Store, object_prefix
from tests.store.conftest import child_env

ARM = REGISTRY["arm_u"]
S = CompileSettings()


def test_address_is_sha256_of_the_canonical_key() -> None:
    key = addr.part_key(ARM, {"Height": 40}, "u", S)
    expected = hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode())
    assert addr.part_address(ARM, {"Height": 40}, "u", S) == expected.hexdigest()
    assert key["source"] == ARM.source_digest()
    assert key["params"] == {"Height": 40, "Radius": 8, "Thickness": 2.2, "Angle": 0}
    assert key["settings"] == {"voxel_pitch_mm": 1, "retraction_mm": 0.2, "circular_segments": 64,
                               "column_samples": 8, "compiler": compile_digest()}


def test_address_is_equal_in_two_separate_processes() -> None:
    values = {"Height": 37.2, "Angle": 15}
    outs = [subprocess.run([sys.executable, "-m", "tests.store._child", "address",
                            json.dumps(values)], capture_output=True, text=True, check=True,
                           env=child_env({"PYTHONHASHSEED": str(seed)})).stdout.strip()
            for seed in (1, 2)]
    assert outs[0] == outs[1] == addr.part_address(ARM, values, "u", S)
    assert addr.is_address(outs[0])


def test_a_move_of_0_4_mm_keeps_the_address_and_0_6_mm_changes_it() -> None:
    base = addr.part_address(ARM, {"Height": 40}, "u", S)
    assert addr.part_address(ARM, {"Height": 40.4}, "u", S) == base
    assert addr.part_address(ARM, {"Height": 39.6}, "u", S) == base
    assert addr.part_address(ARM, {"Height": 40.6}, "u", S) != base
    assert addr.part_address(ARM, {"Height": 40.6}, "u", S) == addr.part_address(
        ARM, {"Height": 41}, "u", S)
    # angles round to whole degrees
    assert addr.part_address(ARM, {"Angle": 10.4}, "u", S) == addr.part_address(
        ARM, {"Angle": 10}, "u", S)
    assert addr.part_address(ARM, {"Angle": 10.6}, "u", S) != addr.part_address(
        ARM, {"Angle": 10}, "u", S)


@pytest.mark.parametrize("settings", [
    CompileSettings(voxel_pitch_mm=0.5), CompileSettings(retraction_mm=0.3),
    CompileSettings(mesh=MeshSettings(circular_segments=32)),
    CompileSettings(column_samples=4)])
def test_every_compile_setting_changes_the_address(settings: CompileSettings) -> None:
    assert addr.part_address(ARM, None, "u", settings) != addr.part_address(ARM, None, "u", S)


def test_solid_and_component_names_change_the_address() -> None:
    xl = REGISTRY["xl320"]
    assert addr.part_address(xl, None, "servo", S) != addr.part_address(xl, None, "servo_horns", S)
    assert addr.part_address(xl, None, "u", S) != addr.part_address(ARM, None, "u", S)


def test_bad_parameters_raise_before_any_address() -> None:
    with pytest.raises(ComponentError):
        addr.part_address(ARM, {"Height": 1000}, "u", S)
    with pytest.raises(ComponentError):
        addr.part_address(ARM, {"Nope": 1}, "u", S)


def test_canonical_numbers() -> None:
    assert addr.encode({"b": 1.0, "a": [2.50, -0.0, 3]}) == b'{"a":[2.5,0,3],"b":1}'
    assert addr.encode({"x": 0.1 + 0.2}) == b'{"x":0.30000000000000004}'
    with pytest.raises(CacheError):
        addr.encode({"x": float("nan")})
    with pytest.raises(CacheError):
        addr.encode({1: "non-string key"})


TRAVERSALS = ["../../etc", "ABC..", "..", "", "/etc/passwd", "a" * 63, "a" * 65, "A" * 64,
              "0" * 63 + "/", "../" + "0" * 61, "0" * 32 + "/../" + "0" * 28, "g" * 64,
              "0" * 64 + "\n", " " + "0" * 63]


@pytest.mark.parametrize("bad", TRAVERSALS)
def test_path_traversal_and_malformed_addresses_are_rejected(bad: str,
                                                             local_store: Store) -> None:
    with pytest.raises(CacheError, match="invalid address"):
        addr.validate(bad)
    with pytest.raises(CacheError, match="invalid address"):
        object_prefix(bad)
    for op in (local_store.get, local_store.contains, local_store.verify,
               local_store.quarantine, local_store.delete):
        with pytest.raises(CacheError, match="invalid address"):
            op(bad)
    with pytest.raises(CacheError, match="invalid address"):
        local_store.put(bad, "part", {}, {}, {})
    assert not (local_store.root.local is not None and local_store.root.local.exists()), \
        "nothing may be created for a rejected address"


def test_a_valid_address_is_accepted() -> None:
    a = "0123456789abcdef" * 4
    assert addr.validate(a) == a
    assert object_prefix(a) == f"objects/01/{a}"
