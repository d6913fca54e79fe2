"""Compiled robots through a compile cache: robot records that reference part records.

A compiled robot is stored as a :class:`~legbots_core.cache.RobotRecord`: its
links (inertials, collision shapes, visuals), joints, tips, legs and URDF as
JSON-native metadata, plus the address of every part whose mesh it draws (the
Merkle edges). The record's **key** is computed without building any CSG: the
robot's name and node tree, its parameters quantized, every component's name,
source digest and quantized parameters, the compile settings and a digest of
the compiler's own sources. Whatever changes a compiled robot changes its key.

On a hit the robot is rebuilt from the record alone; meshes (which the
simulation never reads) load lazily from their part records on first use. A
record whose parts are not all in the store is not a hit (see
:meth:`~legbots_core.cache.CompileCache.robot`): the robot is compiled again,
which rebuilds the missing parts; a part found corrupt when its mesh loads
has the same effect (:class:`LazyMeshes`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

from legbots_core.cache import CacheError, CompileCache, NoCache, RobotRecord
from legbots_core.component import Component, Registry, Solid
from legbots_core.errors import ComponentError
from legbots_core.geometry.collision import CollisionShape
from legbots_core.geometry.massprops import MassProperties
from legbots_core.geometry.mesh import Mesh
from legbots_core.robot.assembly import compile_robot, mesh_key
from legbots_core.robot.check import node_values
from legbots_core.robot.model import CompiledRobot, Joint, Leg, Link, Tip, Visual
from legbots_core.robot.spec import RobotFileError, RobotSpec
from legbots_core.robot.urdf import to_urdf
from legbots_core.solid import (
    COMPILE_SOURCES,
    DEFAULT_SETTINGS,
    CompiledSolid,
    CompileSettings,
    core_digest,
)

RECORD_VERSION = 1
"""Bumped when the layout of :func:`to_record`'s metadata changes."""

def compiler_digest() -> str:
    """sha256 of the core modules that turn compiled parts into a compiled robot."""
    return core_digest("robot", *COMPILE_SOURCES, "cache.py")


def robot_inputs(spec: RobotSpec, registry: Registry, values: Mapping[str, float] | None = None,
                 settings: CompileSettings = DEFAULT_SETTINGS) -> dict[str, Any]:
    """Everything that determines the compiled robot, JSON-native (no CSG built).

    Raises:
        RobotFileError: unknown or out-of-range robot or component parameters.
    """
    resolved = spec.resolve(values)
    nodes = []
    for node in spec.nodes:
        comp = registry.get(node.component)
        if comp is None:
            raise RobotFileError(spec.source, f"{node.key}.component",
                                 f"unknown component {node.component!r}")
        try:
            params = comp.resolve(node_values(node, resolved))
        except ComponentError as e:
            raise RobotFileError(spec.source, node.key, str(e)) from None
        nodes.append({"id": node.id, "component": comp.name, "source": comp.source_digest(),
                      "params": params, "parent": node.parent,
                      "parent_anchor": node.parent_anchor, "anchor": node.anchor,
                      "zero_deg": node.zero_deg, "offset_deg": node.offset_deg,
                      "range_deg": list(node.range_deg)})
    return {"robot": spec.name, "record": RECORD_VERSION, "compiler": compiler_digest(),
            "values": resolved, "nodes": nodes, "settings": dataclasses.asdict(settings)}


# -- CompiledRobot <-> RobotRecord -------------------------------------------------------------

def _mass(m: MassProperties) -> dict[str, Any]:
    return {"mass_kg": m.mass_kg, "com_m": list(m.com_m),
            "inertia_kgm2": [list(r) for r in m.inertia_kgm2], "volume_m3": m.volume_m3}


def _floats(v: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _mass_from(d: Mapping[str, Any]) -> MassProperties:
    return MassProperties(float(d["mass_kg"]), _floats(d["com_m"]),  # type: ignore[arg-type]
                          tuple(_floats(r) for r in d["inertia_kgm2"]), float(d["volume_m3"]))


def to_record(robot: CompiledRobot, part_addresses: Mapping[str, str],
              urdf: str | None = None) -> RobotRecord:
    """``robot`` as a record; ``part_addresses`` maps its mesh keys to part addresses.

    The bulky numbers (collision shapes, visual poses) go into arrays, one row
    per shape or visual in link order; the rest is metadata.

    Raises:
        CacheError: a mesh of the robot has no part address.
    """
    missing = sorted(set(robot.meshes) - set(part_addresses))
    if missing:
        raise CacheError(f"robot {robot.name}: no part address for mesh(es) {', '.join(missing)}")
    refs = {k: part_addresses[k] for k in sorted(robot.meshes)}
    shapes = [s for ln in robot.links for s in ln.collisions]
    visuals = [v for ln in robot.links for v in ln.visuals]
    links = [{"name": ln.name, "component": ln.component, "params": dict(ln.params),
              "component_pose_mm": list(ln.component_pose_mm), "mass": _mass(ln.mass),
              "collisions": [s.kind for s in ln.collisions],
              "visuals": [{"mesh": v.mesh, "kind": v.kind, "name": v.name, "sku": v.sku,
                           "mass_kg": v.mass_kg} for v in ln.visuals]}
             for ln in robot.links]
    meta = {"record": RECORD_VERSION, "name": robot.name, "params": dict(robot.params),
            "voxel_pitch_mm": robot.voxel_pitch_mm, "links": links,
            "joints": [dataclasses.asdict(j) for j in robot.joints],
            "tips": [dataclasses.asdict(t) for t in robot.tips],
            "legs": [dataclasses.asdict(g) for g in robot.legs],
            "meshes": refs}
    arrays = {"collision_size_mm": np.array([s.size_mm for s in shapes]).reshape(-1, 3),
              "collision_pose_mm": np.array([s.pose for s in shapes]).reshape(-1, 16),
              "visual_pose_mm": np.array([v.pose_mm for v in visuals]).reshape(-1, 16)}
    parts = tuple(sorted(set(refs.values())))
    return RobotRecord(meta, arrays, to_urdf(robot) if urdf is None else urdf, parts)


def from_record(record: RobotRecord, meshes: Mapping[str, Mesh]) -> CompiledRobot:
    """The compiled robot held by ``record``, drawing its meshes from ``meshes``.

    Raises:
        CacheError: a record of another layout version.
    """
    m = record.meta
    if m.get("record") != RECORD_VERSION:
        raise CacheError(f"robot record version {m.get('record')!r}, expected {RECORD_VERSION}")
    sizes = np.asarray(record.arrays["collision_size_mm"], dtype=np.float64).tolist()
    poses = np.asarray(record.arrays["collision_pose_mm"], dtype=np.float64).tolist()
    vposes = np.asarray(record.arrays["visual_pose_mm"], dtype=np.float64).tolist()
    links, ns, nv = [], 0, 0
    for ln in m["links"]:
        kinds, vis = ln["collisions"], ln["visuals"]
        links.append(Link(
            ln["name"], ln["component"], {k: float(v) for k, v in ln["params"].items()},
            _floats(ln["component_pose_mm"]), _mass_from(ln["mass"]),
            tuple(CollisionShape(kind, tuple(sizes[ns + i]), tuple(poses[ns + i]))
                  for i, kind in enumerate(kinds)),
            tuple(Visual(v["mesh"], tuple(vposes[nv + i]), v["kind"], v["name"], v["sku"],
                         float(v["mass_kg"])) for i, v in enumerate(vis))))
        ns, nv = ns + len(kinds), nv + len(vis)
    joints = tuple(Joint(j["name"], int(j["parent"]), int(j["child"]), _floats(j["origin_mm"]),
                         float(j["lower_rad"]), float(j["upper_rad"]), float(j["effort_nm"]),
                         float(j["velocity_rad_s"])) for j in m["joints"])
    tips = tuple(Tip(int(t["link"]), _floats(t["position_mm"]))  # type: ignore[arg-type]
                 for t in m["tips"])
    legs = tuple(Leg(int(g["tip"]), tuple(int(k) for k in g["joints"]), float(g["angle_rad"]))
                 for g in m["legs"])
    return CompiledRobot(m["name"], {k: float(v) for k, v in m["params"].items()},
                         float(m["voxel_pitch_mm"]), tuple(links), joints, tips, legs, meshes)


class LazyMeshes(Mapping[str, Mesh]):
    """Mesh key -> mesh, each loaded from its part record on first access.

    Args:
        refs: mesh key -> part address.
        load: part address -> its compiled solid, None if absent or corrupt.
        rebuild: compiles the robot again (rebuilding missing parts); called at
            most once, when a part cannot be loaded. Without it a missing part is
            a :class:`~legbots_core.cache.CacheError`.
    """

    def __init__(self, refs: Mapping[str, str], load: Callable[[str], CompiledSolid | None],
                 rebuild: Callable[[], CompiledRobot] | None = None) -> None:
        self._refs = dict(refs)
        self._load = load
        self._rebuild = rebuild
        self._got: dict[str, Mesh] = {}

    def __getitem__(self, key: str) -> Mesh:
        if key in self._got:
            return self._got[key]
        address = self._refs[key]  # KeyError for a key the robot does not have
        part = self._load(address)
        if part is None:
            if self._rebuild is None:
                raise CacheError(f"mesh {key}: part {address} is not in the store")
            self._got.update(self._rebuild().meshes)
            return self._got[key]
        self._got[key] = part.mesh
        return part.mesh

    def __iter__(self) -> Iterator[str]:
        return iter(self._refs)

    def __len__(self) -> int:
        return len(self._refs)


def compile_cached(spec: RobotSpec, registry: Registry, cache: CompileCache,
                   values: Mapping[str, float] | None = None,
                   settings: CompileSettings = DEFAULT_SETTINGS) -> tuple[str, CompiledRobot]:
    """``compile_robot`` through ``cache``: (the robot record's address, the robot).

    A hit reads one robot record (no CSG build, no part read until a mesh is
    used; the file is checked against the registry only on a miss); a miss, or
    a record some of whose parts are gone, compiles through ``cache.solid`` (so
    only parts whose inputs changed or that are missing are built) and
    publishes the robot record.

    Raises:
        RobotFileError: invalid file, parameter values or geometry.
    """
    key = robot_inputs(spec, registry, values, settings)
    built: list[CompiledRobot] = []

    def compile_parts() -> tuple[CompiledRobot, dict[str, str]]:
        addresses: dict[str, str] = {}

        def solid(component: Component, params: Mapping[str, float], s: Solid,
                  st: CompileSettings) -> CompiledSolid:
            out = cache.solid(component, params, s, st)
            if not isinstance(cache, NoCache):  # the only cache without addresses
                addresses[mesh_key(component.name, params, s)] = cache.solid_address(
                    component, params, s, st)
            return out

        return compile_robot(spec, registry, values, settings, solid), addresses

    def build() -> RobotRecord:
        robot, addresses = compile_parts()
        built.append(robot)
        if isinstance(cache, NoCache):
            return RobotRecord({"record": None})  # NoCache stores nothing
        return to_record(robot, addresses)  # CacheError if a part has no address

    address, record = cache.robot(key, build)
    if built:
        return address, built[0]
    return address, from_record(record, LazyMeshes(record.meta["meshes"], cache.part,
                                                   lambda: compile_parts()[0]))
