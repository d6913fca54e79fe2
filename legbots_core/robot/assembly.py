"""Assemble a robot file into a :class:`~legbots_core.robot.model.CompiledRobot`.

Each node of the tree is one rigid link. A child's pose follows the anchor
convention (components/xl320.py): the female anchor's frame is the pose the
mating male anchor's frame takes, so with A_p and A_c the two anchors' frames
in their components,

    T_child_component_in_parent_component = A_p · Rz(zero + offset + q) · A_c⁻¹.

The child's link frame is the joint frame (A_p · Rz(zero + offset + q) in the
parent component), so the child component sits at A_c⁻¹ in its link. A solid
with ``follows=<anchor>`` (servo horns) belongs to the link on the other side
of the joint at that anchor. Solids are compiled through ``compile_fn`` (a
store-backed cache's ``solid`` method, or plain compilation) and memoized
within the robot: a four-leg robot compiles each distinct part once, and every
servo (a bought model, compiled in its own frame) once in all.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from legbots_core.component import Build, Component, Model, Registry, Solid
from legbots_core.errors import ComponentError, GeometryError
from legbots_core.geometry import csg, massprops
from legbots_core.geometry import transforms as tf
from legbots_core.geometry.mesh import Mesh
from legbots_core.robot.check import anchors_by_name, check_robot, node_values
from legbots_core.robot.model import CompiledRobot, Joint, Leg, Link, Tip, Visual, matrix, pose16
from legbots_core.robot.spec import RobotFileError, RobotSpec
from legbots_core.solid import (
    DEFAULT_SETTINGS,
    CompiledSolid,
    CompileSettings,
    compile_solid,
    split_placement,
)

CompileFn = Callable[[Component, Mapping[str, float], Solid, CompileSettings], CompiledSolid]
"""Compiles one solid of ``component`` built at (quantized) values: the signature of
``CompileCache.solid`` (:mod:`legbots_core.cache`), so a store-backed cache plugs in as
``compile_fn=cache.solid``."""


def plain_compile(component: Component, values: Mapping[str, float], solid: Solid,
                  settings: CompileSettings) -> CompiledSolid:
    """No cache: :func:`legbots_core.solid.compile_solid`."""
    return compile_solid(solid, settings)

Matrix = NDArray[np.float64]


def _rz(angle_rad: float) -> Matrix:
    return tf.rotation_axis_angle((0.0, 0.0, 1.0), math.degrees(angle_rad))


def _mm_to_m(pose_mm: Matrix) -> Matrix:
    out = pose_mm.copy()
    out[:3, 3] *= massprops.MM
    return out


@dataclass(frozen=True)
class Placement:
    """Where each node sits at the zero pose.

    Attributes:
        builds: node id -> its component build.
        component_in_link: node id -> component frame in its link frame (mm).
        link_world: node id -> link frame in the base frame at zero pose (mm).
        joint_origin: node id -> joint origin in the parent link frame (mm),
            absent for the root.
    """

    builds: Mapping[str, Build]
    component_in_link: Mapping[str, Matrix]
    link_world: Mapping[str, Matrix]
    joint_origin: Mapping[str, Matrix]

    def component_world(self, node_id: str) -> Matrix:
        """The component frame of ``node_id`` in the base frame at zero pose (mm)."""
        return tf.mul(self.link_world[node_id], self.component_in_link[node_id])


def _anchor_frame(build: Build, name: str) -> Matrix:
    anchors = _markers_of(build)[0]
    if name not in anchors:
        raise GeometryError(f"component {build.component!r} has no anchor {name!r}")
    return anchors[name].frame


_BUILDS: dict[tuple[str, str], tuple[Component, Build]] = {}
"""(component name, ``repr`` of its sorted resolved parameters) -> (the component, its
build): :func:`built`'s memo."""
_MARKERS: dict[int, tuple[Build, dict[str, csg.MarkerFrame], list[csg.MarkerFrame]]] = {}
"""id of a build -> (the build, its anchors by name, its tips); the entry holds the build,
so its id is not reused while remembered."""
BUILD_ENTRIES = 256
"""Builds :func:`built` keeps before it starts again."""


def built(comp: Component, resolved: Mapping[str, float]) -> Build:
    """``comp.build(resolved)`` for quantized ``resolved``, memoized in the process.

    An optimizer's candidate moves a few parameters: the components whose own
    parameters did not move are the same builds again (a build is a pure function
    of its quantized parameters; its trees are frozen). Keyed by the ``repr`` of the
    parameters (exact values) and checked against the very component object, so a
    re-registered component of the same name builds afresh.
    """
    key = (comp.name, repr(sorted(resolved.items())))
    got = _BUILDS.get(key)
    if got is not None and got[0] is comp:
        return got[1]
    b = comp.build(resolved)
    if len(_BUILDS) >= BUILD_ENTRIES:
        _BUILDS.clear()
        _MARKERS.clear()
    _BUILDS[key] = (comp, b)
    return b


def _markers_of(build: Build) -> tuple[dict[str, csg.MarkerFrame], list[csg.MarkerFrame]]:
    """``build``'s (anchors by name, tips), walked once per build while it is remembered."""
    got = _MARKERS.get(id(build))
    if got is None or got[0] is not build:
        if len(_MARKERS) >= 2 * BUILD_ENTRIES:
            _MARKERS.clear()
        got = _MARKERS[id(build)] = (build, anchors_by_name(build, {}), build.tips())
    return got[1], got[2]


def place(spec: RobotSpec, registry: Registry, values: Mapping[str, float]) -> Placement:
    """Build every component at ``values`` (robot parameters, resolved) and place it.

    Builds come from :func:`built` (the same parameters, the same build).

    Raises:
        RobotFileError: a component rejects its parameter values.
    """
    builds: dict[str, Build] = {}
    cil: dict[str, Matrix] = {}
    world: dict[str, Matrix] = {}
    origin: dict[str, Matrix] = {}
    for node in spec.nodes:
        comp = registry[node.component]
        try:
            resolved = comp.resolve(node_values(node, values))
        except ComponentError as e:
            raise RobotFileError(spec.source, node.key, str(e)) from None
        b = builds[node.id] = built(comp, resolved)
        if node.parent is None:
            cil[node.id], world[node.id] = np.eye(4), np.eye(4)
            continue
        a_p = _anchor_frame(builds[node.parent], node.parent_anchor)
        a_c = _anchor_frame(b, node.anchor)
        turn = math.radians(node.zero_deg + node.offset_deg)
        origin[node.id] = tf.mul(tf.mul(cil[node.parent], a_p), _rz(turn))
        cil[node.id] = tf.invert_rigid(a_c)
        world[node.id] = tf.mul(world[node.parent], origin[node.id])
    return Placement(builds, cil, world, origin)


def assembled_csg(spec: RobotSpec, registry: Registry,
                  values: Mapping[str, float] | None = None) -> csg.Node:
    """The whole robot at zero pose as one CSG tree in the base frame (markers kept, mm)."""
    pl = place(spec, registry, spec.resolve(values))
    return csg.union(*(pl.builds[n.id].assembly().transform(pl.component_world(n.id))
                       for n in spec.nodes))


def mesh_key(component: str, params: Mapping[str, float], solid: Solid) -> str:
    """The key of a compiled solid's mesh in :attr:`CompiledRobot.meshes`: a printed
    part's component, name and parameters; a bought model's content (in its own frame,
    so that every servo of a robot shares one mesh)."""
    if isinstance(solid, Model):
        return f"model-{csg.content_digest(solid)[:16]}"
    text = repr((component, sorted(params.items()), solid.name))
    return f"{component}-{solid.name}-{hashlib.sha256(text.encode()).hexdigest()[:10]}"


def _owner(spec: RobotSpec, node_id: str, anchor: str) -> str:
    """The node on the far side of the joint at ``node_id``'s anchor (itself if unconnected)."""
    node = spec.node(node_id)
    if node.parent is not None and node.anchor == anchor:
        return node.parent
    for child in spec.nodes:
        if child.parent == node_id and child.parent_anchor == anchor:
            return child.id
    return node_id


_CHECKED: dict[tuple[int, ...], tuple[RobotSpec, tuple[object, ...]]] = {}
"""Specs that passed :func:`check_robot`, with the components they were checked against."""


def _check_once(spec: RobotSpec, registry: Registry) -> None:
    """:func:`check_robot`, once per (spec, components) pair.

    The check builds every component at the file's defaults, whatever the values
    compiled; an optimizer compiles one spec hundreds of times. Frozen specs and
    the component objects are held, so an id is never reused while remembered.
    """
    comps = tuple(registry.get(n.component) for n in spec.nodes)
    key = (id(spec), *(id(c) for c in comps))
    if key in _CHECKED:  # the entry holds these very objects: their ids are not reused
        return
    check_robot(spec, registry)
    if len(_CHECKED) > 256:
        _CHECKED.clear()
    _CHECKED[key] = (spec, comps)


def compile_robot(spec: RobotSpec, registry: Registry,
                  values: Mapping[str, float] | None = None,
                  settings: CompileSettings = DEFAULT_SETTINGS,
                  compile_fn: CompileFn = plain_compile) -> CompiledRobot:
    """Compile ``spec`` at robot parameter ``values`` (defaults for the rest).

    Args:
        spec: a parsed robot file.
        registry: component name -> component.
        values: robot parameter overrides, in their units.
        settings: voxel pitch, retraction, mesh settings.
        compile_fn: compiles one solid; inject a store-backed cache here
            (``cache.solid``).

    Raises:
        RobotFileError: invalid file, parameter values or geometry.
    """
    _check_once(spec, registry)
    resolved = spec.resolve(values)
    pl = place(spec, registry, resolved)
    compiled: dict[str, CompiledSolid] = {}
    meshes: dict[str, Mesh] = {}
    parts: dict[str, list[tuple[Visual, CompiledSolid]]] = {n.id: [] for n in spec.nodes}
    for node in spec.nodes:
        b = pl.builds[node.id]
        for solid in b.solids:
            # a bought model compiles once in its own frame; its placement joins the pose
            canonical, placement = split_placement(solid)
            key = mesh_key(b.component, b.params, canonical)
            if key not in compiled:
                try:
                    compiled[key] = compile_fn(registry[node.component], b.params, canonical,
                                               settings)
                except GeometryError as e:
                    raise RobotFileError(spec.source, node.key,
                                         f"component {b.component!r}, solid {solid.name!r}: {e}"
                                         ) from None
                meshes[key] = compiled[key].mesh
            cs = compiled[key]
            owner = node.id if solid.follows is None else _owner(spec, node.id, solid.follows)
            pose = tf.mul(tf.invert_rigid(pl.link_world[owner]), pl.component_world(node.id))
            if placement is not None:
                pose = tf.mul(pose, placement)
            sku = getattr(solid, "sku", "")
            vis = Visual(key, pose16(pose), cs.kind, f"{b.component}/{solid.name}", sku,
                         cs.mass.mass_kg)
            parts[owner].append((vis, cs))
    links: list[Link] = []
    tips: list[Tip] = []
    for i, node in enumerate(spec.nodes):
        b = pl.builds[node.id]
        items = parts[node.id]
        if not items:
            raise RobotFileError(spec.source, node.key, "the link carries no solid")
        mass = massprops.combine([cs.mass.transformed(_mm_to_m(matrix(v.pose_mm)))
                                  for v, cs in items])
        shapes = tuple(s.moved(matrix(v.pose_mm)) for v, cs in items for s in cs.collisions)
        cil = pl.component_in_link[node.id]
        links.append(Link(node.id, b.component, dict(b.params), pose16(cil), mass, shapes,
                          tuple(v for v, _ in items)))
        for t in _markers_of(b)[1]:
            p = tf.mul(cil[:3, :3], t.position_mm) + cil[:3, 3]
            tips.append(Tip(i, (float(p[0]), float(p[1]), float(p[2]))))
    index = {n.id: i for i, n in enumerate(spec.nodes)}
    joints = tuple(
        Joint(f"{n.id}_joint", index[n.parent], index[n.id], pose16(pl.joint_origin[n.id]),
              math.radians(n.range_deg[0]), math.radians(n.range_deg[1]))
        for n in spec.nodes[1:] if n.parent is not None)
    robot = CompiledRobot(spec.name, resolved, settings.voxel_pitch_mm, tuple(links), joints,
                          tuple(tips), (), meshes)
    return CompiledRobot(robot.name, robot.params, robot.voxel_pitch_mm, robot.links,
                         robot.joints, robot.tips, find_legs(robot), robot.meshes)


def find_legs(robot: CompiledRobot) -> tuple[Leg, ...]:
    """One leg per tip, ordered counter-clockwise around +Z starting from +X.

    The leg angle is atan2(y, x) of the tip at the zero pose (docs/facts.md,
    Controller), taken in (0, 2π]: the first leg is the first one counter-clockwise
    from +X, the front-left one; a leg exactly on +X comes last.
    """
    by_child = {j.child: k for k, j in enumerate(robot.joints)}
    pos = robot.tip_positions()
    legs = []
    for t, tip in enumerate(robot.tips):
        chain: list[int] = []
        link = tip.link
        while link in by_child:
            chain.append(by_child[link])
            link = robot.joints[by_child[link]].parent
        angle = math.atan2(float(pos[t, 1]), float(pos[t, 0]))
        if angle < 1e-9:  # a leg on +X (within noise) is the last one, not the first
            angle += 2.0 * math.pi
        legs.append(Leg(t, tuple(reversed(chain)), angle))
    return tuple(sorted(legs, key=lambda leg: leg.angle_rad))
