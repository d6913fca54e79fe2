"""Contract tests over every entry of components.REGISTRY (the XL-320 library).

Each component is built and compiled at its defaults and with each parameter
at its min and at its max (the others at their defaults). The compiled
solids are checked against independent references: trimesh for
watertightness and exact mass properties, manifold booleans for overlaps,
and docs/facts.md for anchors and parameter ranges.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest

from components import REGISTRY, xl320
from legbots_core.component import Build, Model, Part
from legbots_core.errors import GeometryError
from legbots_core.geometry import csg, mesh, voxel
from legbots_core.geometry import massprops as mp
from legbots_core.geometry.export import to_trimesh
from legbots_core.solid import CompiledBuild, compile_component

SLIVER_MM3 = 1.0
"""Largest intersection volume accepted between two solids that only touch (mm³)."""

BODIES = {"body", "body_arms", "body_side", "square_body", "square_body_side"}
LEGS = {"arm_leg", "bottom_leg", "bottom_leg_angle", "side_leg", "u_leg", "u_leg_angle", "u_bar"}
# docs/facts.md "Component library": genders of the anchors (bodies: one per leg).
GENDERS: dict[str, dict[str, str]] = {
    "xl320": {"shaft": "male"},
    "arm_u": {"a": "female", "b": "female"},
    "double_u": {"a": "female", "b": "female"},
    "arm_to_arm": {"a": "female", "b": "female"},
    "arm_to_side": {"a": "female", "b": "male"},
    "side_to_side": {"a": "male", "b": "male"},
    "block": {"a": "male", "b": "male"},
    "arm_leg": {"a": "female"},
    "bottom_leg": {"a": "male"},
    "bottom_leg_angle": {"a": "male"},
    "side_leg": {"a": "male"},
    "u_leg": {"a": "female"},
    "u_leg_angle": {"a": "female"},
    "u_bar": {"a": "female"},
}
BODY_GENDER = {"body": "male", "body_arms": "female", "body_side": "male",
               "square_body": "male", "square_body_side": "male"}
# docs/facts.md "The corpus": the parameter boxes each component must accept (min, max).
CORPUS_BOXES: dict[tuple[str, str], tuple[float, float]] = {
    ("body", "Size"): (20, 150),
    ("body", "Legs"): (4, 8),
    ("body_arms", "Size"): (25, 120),
    ("body_side", "Size"): (30, 150),
    ("body_side", "Legs"): (4, 6),
    ("square_body", "LegsSpacing"): (80, 200),
    ("square_body", "Width"): (35, 120),
    ("square_body_side", "LegsSpacing"): (20, 350),
    ("square_body_side", "Width"): (20, 200),
    ("square_body_side", "Legs"): (4, 6),
    ("double_u", "Height"): (30, 200),
    ("arm_to_arm", "Distance"): (30, 200),
    ("arm_to_side", "Distance"): (45, 200),
    ("side_to_side", "Size"): (60, 200),
    ("arm_leg", "SizeA"): (30, 200),
    ("arm_leg", "SizeTop"): (0, 15),
    ("bottom_leg", "SizeA"): (20, 150),
    ("bottom_leg", "FixationAngle"): (-45, 45),
    ("bottom_leg_angle", "SizeA"): (30, 200),
    ("bottom_leg_angle", "FixationAngle"): (-60, 60),
    ("side_leg", "SizeA"): (50, 200),
    ("side_leg", "FixationAngle"): (-30, 30),
    ("u_leg", "Height"): (30, 200),
    ("u_leg_angle", "SizeA"): (30, 150),
    ("u_leg_angle", "Angle"): (-30, 45),
    ("u_bar", "BarLength"): (30, 150),
    ("u_bar", "BarRadius"): (5, 10),
}


def _cases() -> list[tuple[str, tuple[tuple[str, float], ...]]]:
    out: list[tuple[str, tuple[tuple[str, float], ...]]] = []
    for name, comp in REGISTRY.items():
        out.append((name, ()))
        for p in comp.params:
            for v in sorted({p.min, p.max}):
                out.append((name, ((p.name, v),)))
    return out


CASES = _cases()
IDS = [f"{n}-{'-'.join(f'{k}={v:g}' for k, v in vals) or 'default'}" for n, vals in CASES]
DEFAULTS = [n for n in REGISTRY]


@functools.cache
def compiled(name: str, values: tuple[tuple[str, float], ...] = ()) -> CompiledBuild:
    """The compiled build, shared by the tests of one case."""
    return compile_component(REGISTRY[name], dict(values))


def _intersection_mm3(a: csg.Node, b: csg.Node) -> float:
    try:
        return mesh.evaluate(csg.Intersection((a, b))).volume_mm3
    except GeometryError:  # empty intersection
        return 0.0


def _plain(node: csg.Node) -> csg.Node:
    """``node`` without its visual-only cuts (holes): more material, so a safe overlap probe."""
    if isinstance(node, csg.Difference):
        cuts = tuple(_plain(c) for c in node.cuts
                     if not (isinstance(c, csg.Tagged) and csg.VISUAL_ONLY in c.tags))
        base = _plain(node.base)
        return csg.Difference(base, cuts) if cuts else base
    if isinstance(node, csg.Union):
        return csg.Union(tuple(_plain(c) for c in node.children))
    if isinstance(node, csg.Intersection):
        return csg.Intersection(tuple(_plain(c) for c in node.children))
    if isinstance(node, csg.Transform):
        return csg.Transform(node.matrix, _plain(node.child))
    if isinstance(node, csg.Tagged):
        return csg.Tagged(_plain(node.child), node.tags)
    return node


def _boxes_meet(a: mesh.Mesh, b: mesh.Mesh) -> bool:
    ba, bb = a.bounds_mm, b.bounds_mm
    return bool(np.all(ba[0] < bb[1]) and np.all(bb[0] < ba[1]))


def test_registry_holds_the_whole_library() -> None:
    assert set(REGISTRY) == set(GENDERS) | BODIES
    for name, comp in REGISTRY.items():
        assert comp.name == name


@pytest.mark.parametrize(("name", "values"), CASES, ids=IDS)
def test_compiles_to_watertight_physical_solids(name: str,
                                                values: tuple[tuple[str, float], ...]) -> None:
    cb = compiled(name, values)
    assert cb.solids
    for s in cb.solids:
        tm = to_trimesh(s.mesh)
        assert tm.is_watertight and tm.is_winding_consistent, s.name
        assert s.mesh.volume_mm3 > 0, s.name
        assert np.all(np.isfinite(s.mass.inertia)) and np.all(np.isfinite(s.mass.com)), s.name
        assert s.mass.is_physical(), s.name
    assert cb.mass.is_physical()


@pytest.mark.parametrize(("name", "values"), CASES, ids=IDS)
def test_printed_parts_are_one_shell_each(name: str,
                                          values: tuple[tuple[str, float], ...]) -> None:
    for s in compiled(name, values).parts:
        tm = to_trimesh(s.mesh)
        assert tm.body_count == 1, f"{s.name}: {tm.body_count} shells (split or closed void)"


@pytest.mark.parametrize(("name", "values"), CASES, ids=IDS)
def test_anchors_and_tips_follow_the_conventions(name: str,
                                                 values: tuple[tuple[str, float], ...]) -> None:
    b = compiled(name, values).build
    got = {a.name: a.gender for a in b.anchors()}
    assert len(got) == len(b.anchors()), "anchor names must be unique"
    if name in BODIES:
        legs = int(b.params["Legs"])
        assert got == {f"leg{k}": BODY_GENDER[name] for k in range(1, legs + 1)}
    else:
        assert got == GENDERS[name]
    assert all(a.connector == xl320.CONNECTOR for a in b.anchors())
    tips = b.tips()
    assert [t.name for t in tips] == (["tip"] if name in LEGS else [])
    for a in b.anchors():
        assert np.allclose(a.frame[:3, :3].T @ a.frame[:3, :3], np.eye(3), atol=1e-9)


def _servo_models_by_anchor(b: Build) -> dict[str, tuple[Model, Model]]:
    bodies = {m.name: m for m in b.models if m.follows is None}
    horns = {m.follows: m for m in b.models if m.follows is not None}
    out = {}
    for m in bodies.values():
        (anchor,) = [mk for mk in csg.markers(m.shape) if mk.kind == "anchor"]
        out[anchor.name] = (m, horns[anchor.name])
    return out


@pytest.mark.parametrize("name", DEFAULTS)
def test_every_male_anchor_is_a_servo_shaft_with_following_horns(name: str) -> None:
    b = compiled(name).build
    males = {a.name for a in b.anchors() if a.gender == "male"}
    servos = _servo_models_by_anchor(b)
    assert set(servos) == males
    for anchor, (body, horns) in servos.items():
        assert body.mass_kg == xl320.MASS_KG and horns.follows == anchor
    # Only horns follow an anchor: every printed part belongs to the component's own link.
    assert all(p.follows is None for p in b.parts)


@pytest.mark.parametrize(("name", "values"), CASES, ids=IDS)
def test_no_solid_cuts_into_another_at_the_zero_pose(name: str,
                                                     values: tuple[tuple[str, float], ...]) -> None:
    cb = compiled(name, values)
    shapes = {s.name: _plain(s.shape) for s in cb.build.solids}
    for s, o in itertools.combinations(cb.solids, 2):
        if _boxes_meet(s.mesh, o.mesh):
            v = _intersection_mm3(shapes[s.name], shapes[o.name])
            assert v < SLIVER_MM3, f"{s.name} and {o.name} overlap by {v:.1f} mm3"


@pytest.mark.parametrize(("name", "values"), CASES, ids=IDS)
def test_a_servo_clamped_at_each_female_anchor_clears_the_parts(
        name: str, values: tuple[tuple[str, float], ...]) -> None:
    b = compiled(name, values).build
    servo = _plain(csg.union(xl320.body_shape(), xl320.horns_shape()))
    placed = [servo.transform(a.frame) for a in b.anchors() if a.gender == "female"]
    if not placed:
        return
    for p in b.parts:
        v = _intersection_mm3(_plain(p.shape), csg.union(*placed))
        assert v < SLIVER_MM3, f"a clamped servo cuts {p.name} by {v:.1f} mm3"


@pytest.mark.parametrize("name", sorted(LEGS))
def test_the_tip_lies_on_the_foot_surface(name: str) -> None:
    b = compiled(name).build
    (tip,) = b.tips()
    (part,) = [p for p in b.parts if csg.markers(p.shape) and any(
        m.kind == "tip" for m in csg.markers(p.shape))]
    probe = csg.Sphere(1.0).transform(tip.frame)
    v = _intersection_mm3(part.shape, probe)
    full = mesh.evaluate(probe).volume_mm3
    assert 0.05 * full < v < 0.95 * full  # half in, half out: on the surface


CollisionKey = tuple[str, tuple[float, ...], tuple[float, ...]]


def _collision_key(kind: str, size: tuple[float, float, float], pose: np.ndarray
                   ) -> CollisionKey:
    return (kind, tuple(float(v) for v in np.round(size, 6)),
            tuple(float(v) for v in np.round(pose.reshape(16), 6)))


@pytest.mark.parametrize("name", DEFAULTS)
def test_collision_shapes_hold_no_visual_only_primitive(name: str) -> None:
    cb = compiled(name)
    r = 0.2
    details = 0
    for solid, compiled_solid in zip(cb.build.solids, cb.solids, strict=True):
        got = {_collision_key(c.kind, c.size_mm, c.matrix) for c in compiled_solid.collisions}
        for node, m, tags in csg.walk(solid.shape):
            if csg.VISUAL_ONLY not in tags or not isinstance(node, csg.Box | csg.Cylinder):
                continue
            if isinstance(node, csg.Box):
                key = _collision_key("box", tuple(np.asarray(node.size_mm) - 2 * r), m)
            else:
                key = _collision_key("cylinder", (node.radius_mm - r, node.height_mm - 2 * r,
                                                  0.0), m)
            details += 1
            assert key not in got, f"{solid.name}: a visual-only {type(node).__name__} collides"
        if isinstance(solid, Model) and solid.follows is None:
            (box,) = compiled_solid.collisions  # the servo's plain box
            assert box.kind == "box"
            assert np.allclose(box.size_mm, np.asarray(xl320.BODY_MM) - 2 * r)
        if isinstance(solid, Model) and solid.follows is not None:
            assert compiled_solid.collisions == ()  # horns never collide
    assert details > 0, "no screw hole or bore tagged visual-only"


SOLIDS = [(n, s.name) for n in REGISTRY for s in REGISTRY[n].build().solids]
# Solids whose voxel inertia, taken by centre sampling alone (the paper's plain
# method, massprops.from_voxels) at 1 mm pitch, is off by more than 2 %: a 2.2 mm
# wall gets 2 or 3 layers, and edges at 45° to the lattice bias a rotated servo
# box by 2–3 %. The compiler integrates the rays along their length instead
# (voxel.column_moments), which brings all of them within 2 % at 1 mm (test
# below); centre sampling must still converge at 0.2 mm (11 layers per wall).
_ROT = "servo box at 45 deg to the voxel lattice (2.6-2.7 % at 1 mm)"
_THIN = "2.2 mm walls get 2 or 3 voxel layers at 1 mm (mass shifts between walls)"
COARSE_PITCH_OFF: dict[tuple[str, str], str] = {
    ("body", "servo1"): _ROT,
    ("body", "servo2"): _ROT,
    ("body", "servo3"): _ROT,
    ("body", "servo4"): _ROT,
    ("body_side", "servo1"): _ROT,
    ("body_side", "servo2"): _ROT,
    ("body_side", "servo3"): _ROT,
    ("body_side", "servo4"): _ROT,
    ("body_arms", "frame"): _THIN,
    ("double_u", "u"): _THIN,
    ("arm_leg", "leg"): _THIN,
    ("bottom_leg", "leg"): _THIN,
    ("bottom_leg_angle", "leg"): _THIN,
    ("u_leg_angle", "leg"): _THIN,
    ("u_bar", "u_bar"): _THIN,
}


def _principal_error(solid: Part | Model, grid: voxel.VoxelGrid, mass_kg: float) -> float:
    m = mesh.evaluate(solid.shape)
    tm = to_trimesh(m)
    tm.density = mass_kg / tm.volume  # kg/mm³: equal masses
    exact = np.sort(np.linalg.eigvalsh(np.asarray(tm.moment_inertia))) * mp.MM**2
    got, _ = mp.from_voxels(grid, total_mass_kg=mass_kg).principal()
    return float(np.max(np.abs(got / exact - 1.0)))


def _solid(name: str, solid: str) -> Part | Model:
    (s,) = [x for x in compiled(name).build.solids if x.name == solid]
    return s


@pytest.mark.parametrize(("name", "solid"), SOLIDS, ids=[f"{n}-{s}" for n, s in SOLIDS])
def test_voxel_principal_moments_match_trimesh_at_1mm(name: str, solid: str) -> None:
    (cs,) = [x for x in compiled(name).solids if x.name == solid]
    tm = to_trimesh(cs.mesh)
    tm.density = cs.mass.mass_kg / tm.volume  # kg/mm³: equal masses
    exact = np.sort(np.linalg.eigvalsh(np.asarray(tm.moment_inertia))) * mp.MM**2
    got, _ = cs.mass.principal()
    assert np.allclose(got, exact, rtol=0.02), got / exact - 1
    assert np.allclose(cs.mass.com, np.asarray(tm.center_mass) * mp.MM, atol=0.5 * mp.MM)


@pytest.mark.parametrize(("name", "solid"), sorted(COARSE_PITCH_OFF),
                         ids=[f"{n}-{s}" for n, s in sorted(COARSE_PITCH_OFF)])
def test_centre_sampled_voxels_converge_at_fine_pitch(name: str, solid: str) -> None:
    s = _solid(name, solid)
    grid = voxel.voxelize(mesh.evaluate(s.shape), 0.2)
    assert _principal_error(s, grid, 1e-3) < 0.02


@pytest.mark.parametrize(("name", "solid"), SOLIDS, ids=[f"{n}-{s}" for n, s in SOLIDS])
def test_fine_voxels_weigh_the_mesh_volume(name: str, solid: str,
                                           request: pytest.FixtureRequest) -> None:
    if name == "body_side" and solid.endswith("_horns"):
        # 3 mm discs whose faces sit at 45° to the lattice: +3.9 % at 0.2 mm (alignment bias).
        request.applymarker(pytest.mark.xfail(reason="thin disc at 45 deg to the lattice",
                                              strict=True))
    m = mesh.evaluate(_solid(name, solid).shape)
    grid = voxel.voxelize(m, 0.2)
    assert grid.volume_mm3 == pytest.approx(m.volume_mm3, rel=0.01)


@pytest.mark.parametrize(("name", "param"), sorted(CORPUS_BOXES))
def test_parameter_ranges_cover_the_corpus_boxes(name: str, param: str) -> None:
    lo, hi = CORPUS_BOXES[(name, param)]
    p = REGISTRY[name].param(param)
    assert p.min <= lo and hi <= p.max


def test_lengths_are_whole_mm_and_thickness_tenths() -> None:
    for comp in REGISTRY.values():
        for p in comp.params:
            if p.name == "Thickness":
                assert p.step == pytest.approx(0.1) and p.min >= 2.2
            elif p.unit in ("mm", "deg", "count"):
                assert p.step == 1.0, (comp.name, p.name)


def test_odd_legs_on_a_rectangular_body_is_a_user_error() -> None:
    from legbots_core.errors import ComponentError

    with pytest.raises(ComponentError, match="even number of legs"):
        REGISTRY["square_body"].build({"Legs": 5})
