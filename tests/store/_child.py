"""Child processes for the store tests (run as ``python -m tests.store._child MODE ...``).

Modes:
    address VALUES_JSON      print the arm_u "u" part address at VALUES
    compile ROOT SYNC_DIR I  wait for SYNC_DIR/go, compile robot r03, print a JSON summary
    stall ROOT               publish one part but stop before the manifest (print READY, sleep)
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from components import REGISTRY, corpus
from legbots_core.cache import RobotRecord
from legbots_core.robot import CompiledRobot, compile_cached, to_record
from legbots_core.solid import CompiledSolid, CompileSettings, compile_solid
from store import address as addr
from store.artifacts import open_store
from store.cache import StoreCache
from store.parts import get_robot, part_payload

SETTINGS = CompileSettings()


def solid_digest(c: CompiledSolid) -> str:
    """sha256 of everything in a compiled solid."""
    h = hashlib.sha256()
    for a in (c.mesh.vertices, c.mesh.faces, c.grid.occupancy, c.grid.origin_mm):
        h.update(np.ascontiguousarray(a).tobytes())
    attrs, _, _ = part_payload(c)  # JSON-native: numpy and Python floats hash alike
    h.update(addr.encode({"name": c.name, "kind": c.kind, **attrs}))
    return h.hexdigest()


def record_digest(r: RobotRecord) -> str:
    """sha256 of everything in a robot record."""
    h = hashlib.sha256(addr.encode(dict(r.meta)))
    for k in sorted(r.arrays):
        h.update(k.encode())
        h.update(np.ascontiguousarray(r.arrays[k]).tobytes())
    h.update(r.urdf.encode())
    h.update(",".join(r.parts).encode())
    return h.hexdigest()


ROBOT = "r03"
"""The corpus robot of the store tests: 4 legs of 2 joints, 9 distinct parts."""
COARSE = CompileSettings(voxel_pitch_mm=2.0)


def robot_digest(robot: CompiledRobot, rec: RobotRecord) -> str:
    """sha256 of everything in a compiled robot (its record rebuilt from it, URDF included)."""
    return record_digest(to_record(robot, rec.meta["meshes"]))


def compile_robot(cache: StoreCache, values: Mapping[str, float] | None = None
                  ) -> tuple[str, RobotRecord, list[CompiledSolid], CompiledRobot]:
    """Corpus robot r03 (2 mm voxels) through the store.

    Returns its record's address, the record and its parts as stored, and the
    compiled robot (the one built here on a miss, the one loaded on a hit).
    """
    address, robot = compile_cached(corpus.load(ROBOT), REGISTRY, cache, values, COARSE)
    rec = get_robot(cache.store, address)
    assert rec is not None
    solids = [cache.part(a) for a in rec.parts]
    assert all(s is not None for s in solids)
    return address, rec, solids, robot  # type: ignore[return-value]


def _open(root: str) -> Any:
    return open_store(root)


def main(argv: list[str]) -> None:
    mode = argv[0]
    if mode == "address":
        values = json.loads(argv[1])
        print(addr.part_address(REGISTRY["arm_u"], values, "u", SETTINGS))
    elif mode == "compile":
        root, sync, index = argv[1], Path(argv[2]), argv[3]
        st = _open(root)
        (sync / f"ready-{index}").touch()
        while not (sync / "go").exists():
            time.sleep(0.002)
        a, rec, solids, robot = compile_robot(StoreCache(st))
        print(json.dumps({"robot": a, "record": record_digest(rec),
                          "compiled": robot_digest(robot, rec),
                          "solids": [solid_digest(s) for s in solids],
                          "stats": st.stats().as_dict()}))
    elif mode == "stall":
        st = _open(argv[1])
        real = st.root.publish

        class Stall(Mapping[str, bytes]):
            """Files whose manifest, fetched last, never comes."""

            def __init__(self, files: Mapping[str, bytes], last: str) -> None:
                self.files, self.last = files, last

            def __getitem__(self, k: str) -> bytes:
                if k == self.last:
                    print("READY", flush=True)
                    time.sleep(600)
                return self.files[k]

            def __iter__(self) -> Iterator[str]:
                return iter(self.files)

            def __len__(self) -> int:
                return len(self.files)

        st.root.publish = lambda prefix, files, last: real(prefix, Stall(files, last), last)
        comp = REGISTRY["arm_u"]
        solid = comp.build().parts[0]
        key = addr.part_key(comp, None, solid.name, SETTINGS)
        attrs, arrays, refs = part_payload(compile_solid(solid, SETTINGS))
        st.put(addr.digest(key), "part", key, attrs, arrays, refs)
    else:
        raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    main(sys.argv[1:])
