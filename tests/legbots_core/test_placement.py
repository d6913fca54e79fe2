"""Bought models compile once in their own frame and are moved into place, exactly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from components import REGISTRY, xl320
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf
from legbots_core.geometry.mesh import evaluate
from legbots_core.solid import (
    PLACED_MODEL,
    CompileSettings,
    compile_solid,
    place_compiled,
    split_placement,
)

S = CompileSettings(voxel_pitch_mm=1.0)
POSE = tf.translation((31.7, -12.2, 8.4)) @ tf.rotation_xyz((30.0, -15.0, 75.0))


def test_a_placed_model_splits_into_the_model_and_its_pose() -> None:
    body, horns = xl320.servo_models(POSE, prefix="servo3", anchor="shaft3")
    other, _ = xl320.servo_models(tf.translation((5.0, 0.0, 0.0)), prefix="s", anchor="a")
    (c1, m1), (c2, m2) = split_placement(body), split_placement(other)
    np.testing.assert_allclose(m1, POSE, atol=1e-12)
    np.testing.assert_allclose(m2, tf.translation((5.0, 0.0, 0.0)), atol=1e-12)
    assert c1 == c2 and c1.name == PLACED_MODEL  # same model: anchors and names aside
    assert not csg.markers(c1.shape) and csg.markers(body.shape)
    assert split_placement(horns)[0].follows is None and horns.follows == "shaft3"


def test_printed_parts_are_not_split() -> None:
    u = REGISTRY["arm_u"].build().parts[0]
    assert split_placement(u) == (u, None)
    moved = csg.Box((2.0, 2.0, 2.0)).translate((1.0, 0.0, 0.0))  # a rigid transform on top
    assert split_placement(replace(u, shape=moved))[1] is None  # parts compile in place


@pytest.mark.parametrize("which", [0, 1])
def test_moving_the_compiled_model_matches_compiling_it_in_place(which: int) -> None:
    solid = xl320.servo_models(POSE)[which]
    moved = compile_solid(solid, S)  # compiled in its own frame, then moved
    canonical, placement = split_placement(solid)
    assert placement is not None
    again = place_compiled(compile_solid(canonical, S), placement, solid.name)
    assert moved.name == solid.name == again.name
    np.testing.assert_array_equal(moved.mesh.vertices, again.mesh.vertices)
    # the mesh is the placed tree's own mesh, to rounding
    direct = evaluate(solid.shape, S.mesh)
    assert moved.mesh.volume_mm3 == pytest.approx(direct.volume_mm3, rel=1e-9)
    np.testing.assert_allclose(moved.mesh.bounds_mm, direct.bounds_mm, atol=1e-9)
    # the mass properties move exactly; against voxelizing the placed tree they agree
    # to the discretization of a 1 mm lattice
    placed = _compile_in_place(solid)
    assert moved.mass.mass_kg == pytest.approx(placed.mass.mass_kg, rel=1e-9)
    np.testing.assert_allclose(moved.mass.com_m, placed.mass.com_m, atol=3e-4)
    np.testing.assert_allclose(moved.mass.inertia_kgm2, placed.mass.inertia_kgm2,
                               rtol=0.03, atol=2e-3 * np.abs(placed.mass.inertia).max())
    assert sorted(s.kind for s in moved.collisions) == sorted(
        s.kind for s in placed.collisions)
    for a, b in zip(sorted(moved.collisions, key=lambda s: s.pose),
                    sorted(placed.collisions, key=lambda s: s.pose), strict=True):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)
        np.testing.assert_allclose(a.size_mm, b.size_mm, atol=1e-9)


def _compile_in_place(solid):  # type: ignore[no-untyped-def]
    """The pre-split compile: the placed tree voxelized in the component frame."""
    from legbots_core.component import Part

    as_part = Part(solid.name, solid.shape, density_kg_m3=solid.density_kg_m3)
    c = compile_solid(as_part, S)  # parts are not split
    if solid.mass_kg is None:
        return c
    scale = solid.mass_kg / c.mass.mass_kg
    mp = c.mass
    return replace(c, mass=type(mp).make(solid.mass_kg, mp.com, mp.inertia * scale,
                                         mp.volume_m3))


def test_markers_bare_or_placed_do_not_split_a_models_address() -> None:
    box = csg.Box((2.0, 3.0, 4.0))
    a = csg.union(box, csg.Anchor("one", "male"))
    b = csg.union(box, csg.Anchor("two", "female").translate((5.0, 0.0, 0.0)),
                  csg.Tip().rotate((0.0, 90.0, 0.0)))
    assert csg.without_markers(a) == csg.without_markers(b) == csg.Union((box,))
    assert csg.content_digest(csg.without_markers(a)) == csg.content_digest(
        csg.without_markers(b))
    cut = csg.Difference(box, (csg.Cylinder(0.5, 9.0), csg.Tip()))
    assert csg.without_markers(cut) == csg.Difference(box, (csg.Cylinder(0.5, 9.0),))
