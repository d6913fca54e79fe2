"""Part and robot artifacts: compiled solids and generic robot records in the store.

A **part** artifact holds one :class:`~legbots_core.solid.CompiledSolid`:

- arrays ``vertices`` (n, 3) float64 mm, ``faces`` (m, 3) int64, ``occupancy``
  (nx, ny, nz) bool (bit-packed on disk);
- attributes ``solid`` (name, kind), ``grid`` (origin_mm, pitch_mm),
  ``mass`` (mass_kg, com_m, inertia_kgm2, volume_m3, SI) and ``collisions``
  (kind, size_mm, pose: 16 floats, mm).

Round trips are exact (float64 stored as float64).

A **robot** artifact holds a :class:`~legbots_core.cache.RobotRecord`: its
metadata under the attribute ``meta``, its arrays as ``array.<name>``, its URDF
as the UTF-8 bytes array ``urdf``, and the addresses of its parts as references
(the Merkle edges that ``gc`` follows).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from legbots_core.cache import CacheError, RobotRecord
from legbots_core.component import Component, Solid
from legbots_core.errors import ComponentError
from legbots_core.geometry.collision import CollisionShape
from legbots_core.geometry.massprops import MassProperties
from legbots_core.geometry.mesh import Mesh
from legbots_core.geometry.voxel import VoxelGrid
from legbots_core.solid import (
    CompiledSolid,
    CompileSettings,
    compile_solid,
    place_compiled,
    split_placement,
)
from store import address as addr
from store.artifacts import Artifact, Payload, Store

_ARRAY = "array."


def part_payload(c: CompiledSolid) -> Payload:
    """The (attrs, arrays, refs) of a part artifact."""
    mp = c.mass
    attrs = {
        "solid": {"name": c.name, "kind": c.kind},
        "grid": {"origin_mm": [float(v) for v in c.grid.origin_mm], "pitch_mm": c.grid.pitch_mm},
        "mass": {"mass_kg": mp.mass_kg, "com_m": list(mp.com_m),
                 "inertia_kgm2": [list(r) for r in mp.inertia_kgm2], "volume_m3": mp.volume_m3},
        "collisions": [{"kind": s.kind, "size_mm": list(s.size_mm), "pose": list(s.pose)}
                       for s in c.collisions],
    }
    arrays = {"vertices": c.mesh.vertices, "faces": c.mesh.faces, "occupancy": c.grid.occupancy}
    return attrs, arrays, ()


def part_from(art: Artifact) -> CompiledSolid:
    """The compiled solid held by a part artifact.

    Raises:
        CacheError: the artifact is not a part.
    """
    if art.kind != "part":
        raise CacheError(f"{art.address} is a {art.kind} artifact, not a part")
    a, arr = art.attrs, art.arrays
    m = a["mass"]
    mass = MassProperties(float(m["mass_kg"]), tuple(float(v) for v in m["com_m"]),  # type: ignore[arg-type]
                          tuple(tuple(float(v) for v in r) for r in m["inertia_kgm2"]),
                          float(m["volume_m3"]))
    shapes = tuple(CollisionShape(s["kind"], tuple(float(v) for v in s["size_mm"]),  # type: ignore[arg-type]
                                  tuple(float(v) for v in s["pose"])) for s in a["collisions"])
    grid = VoxelGrid(np.asarray(arr["occupancy"], dtype=bool),
                     np.asarray(a["grid"]["origin_mm"], dtype=np.float64),
                     float(a["grid"]["pitch_mm"]))
    mesh = Mesh(np.asarray(arr["vertices"], dtype=np.float64),
                np.asarray(arr["faces"], dtype=np.int64))
    return CompiledSolid(a["solid"]["name"], a["solid"]["kind"], mesh, grid, mass, shapes)


def get_or_build_part(store: Store, component: Component, values: Mapping[str, float] | None,
                      solid_name: str, settings: CompileSettings) -> CompiledSolid:
    """The solid ``solid_name`` of ``component`` at ``values``, through the store
    (see :func:`get_or_build_solid`).

    Raises:
        ComponentError: bad parameters, an unknown solid name or bad geometry.
    """
    solids = component.build(values).solids
    for s in solids:
        if s.name == solid_name:
            return get_or_build_solid(store, component, values, s, settings)
    names = ", ".join(s.name for s in solids)
    raise ComponentError(component.name, f"no solid {solid_name!r} (solids: {names})")


class PartMemory:
    """The parts one process has read or built, by address, up to ``max_bytes`` of
    arrays (least recently used out first; the part put last is kept even when it alone
    is larger); safe to share between threads.

    Every robot compile of an evaluator reads each of its parts, and most of them are
    the same from one candidate to the next (the servos and brackets always; a part
    that follows one parameter whenever that parameter repeats): a part read from the
    store is one manifest, its payload files, a digest over them and a decode
    (docs/sim-speed.md, "Compile"). What is held was verified when read, or decoded
    from the bytes this process wrote; its arrays are made read-only, since robots
    share them.

    A held part is returned only while the store still lists it (one manifest
    existence check, as a robot record hit makes for each of its parts): one deleted
    or quarantined since is read or built again, so a robot record published after it
    never references a part that is not there.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._parts: OrderedDict[str, tuple[CompiledSolid, int]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, store: Store, address: str) -> CompiledSolid | None:
        """The part held for ``address`` if ``store`` still lists it, else None."""
        with self._lock:
            got = self._parts.get(address)
            if got is None:
                return None
            self._parts.move_to_end(address)
        if store.contains(address):
            return got[0]
        self.forget(address)
        return None

    def put(self, address: str, part: CompiledSolid) -> None:
        """Hold ``part`` (its arrays made read-only); older parts go past the bound."""
        arrays = (part.mesh.vertices, part.mesh.faces, part.grid.occupancy)
        for a in arrays:
            a.setflags(write=False)
        size = sum(a.nbytes for a in arrays)
        with self._lock:
            old = self._parts.pop(address, None)
            if old is not None:
                self._bytes -= old[1]
            self._parts[address] = (part, size)
            self._bytes += size
            while self._bytes > self.max_bytes and len(self._parts) > 1:
                _, (_, n) = self._parts.popitem(last=False)
                self._bytes -= n

    def forget(self, address: str) -> None:
        """Drop the part held for ``address``, if any."""
        with self._lock:
            old = self._parts.pop(address, None)
            if old is not None:
                self._bytes -= old[1]

    def __len__(self) -> int:
        with self._lock:
            return len(self._parts)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays held."""
        with self._lock:
            return self._bytes


def stored_part(store: Store, address: str, memory: PartMemory | None = None
                ) -> CompiledSolid | None:
    """The part at ``address``: from ``memory`` (see :class:`PartMemory`), else read and
    verified (then held); None if absent or found corrupt (quarantined).

    Raises:
        CacheError: a malformed address or an artifact of another kind.
    """
    if memory is not None:
        held = memory.get(store, address)
        if held is not None:
            return held
    art = store.get(address)
    if art is None:
        return None
    out = part_from(art)
    if memory is not None:
        memory.put(address, out)
    return out


def get_or_build_solid(store: Store, component: Component | None,
                       values: Mapping[str, float] | None, solid: Solid,
                       settings: CompileSettings,
                       memory: PartMemory | None = None) -> CompiledSolid:
    """``solid`` of ``component`` built at ``values``, through the store: hit -> load,
    miss -> compile and put, under :func:`store.address.solid_store_key`. With
    ``memory``, a part held there is a hit without a read, and a part read or built is
    held.

    A bought model is compiled in its own frame and moved into place
    (:func:`legbots_core.solid.split_placement`): one artifact for every XL-320.
    """
    key = addr.solid_store_key(component, values, solid, settings)
    address = addr.digest(key)
    canonical, placement = split_placement(solid)  # (solid, None) for a printed part
    out = None if memory is None else memory.get(store, address)
    if out is not None:
        store.count(hits=1)
    else:
        art = store.get_or_build(address, "part", key,
                                 lambda: part_payload(compile_solid(canonical, settings)))
        out = part_from(art)
        if memory is not None:
            memory.put(address, out)
    return out if placement is None else place_compiled(out, placement, solid.name)


def robot_payload(record: RobotRecord) -> Payload:
    """The (attrs, arrays, refs) of a robot artifact.

    Raises:
        CacheError: a reserved or bad array name, or bad part addresses.
    """
    arrays: dict[str, NDArray[Any]] = {f"{_ARRAY}{k}": v for k, v in record.arrays.items()}
    arrays["urdf"] = np.frombuffer(record.urdf.encode(), dtype=np.uint8)
    return {"meta": dict(record.meta)}, arrays, tuple(addr.validate(p) for p in record.parts)


def robot_from(art: Artifact) -> RobotRecord:
    """The record held by a robot artifact.

    Raises:
        CacheError: the artifact is not a robot.
    """
    if art.kind != "robot":
        raise CacheError(f"{art.address} is a {art.kind} artifact, not a robot")
    arrays = {k[len(_ARRAY):]: v for k, v in art.arrays.items() if k.startswith(_ARRAY)}
    urdf = np.asarray(art.arrays["urdf"], dtype=np.uint8).tobytes().decode()
    return RobotRecord(dict(art.attrs["meta"]), arrays, urdf, art.refs)


def put_robot(store: Store, key: Mapping[str, Any], record: RobotRecord) -> str:
    """Publish ``record`` under the address of ``key`` (see :func:`store.address.robot_key`).

    Returns the address (whether this call or an earlier one published it).
    """
    k = addr.robot_key(key)
    a = addr.digest(k)
    attrs, arrays, refs = robot_payload(record)
    store.put(a, "robot", k, attrs, arrays, refs)
    return a


def get_robot(store: Store, address: str) -> RobotRecord | None:
    """The robot record at ``address``; None if absent or found corrupt (quarantined).

    Raises:
        CacheError: a malformed address or an artifact of another kind.
    """
    art = store.get(address)
    return None if art is None else robot_from(art)
