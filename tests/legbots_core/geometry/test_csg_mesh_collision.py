"""CSG trees: markers through transforms, meshing, and the collision approximation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from legbots_core.errors import GeometryError
from legbots_core.geometry import collision, csg, mesh
from legbots_core.geometry import transforms as tf

angles = st.floats(-180, 180, allow_nan=False)
coords = st.floats(-100, 100, allow_nan=False)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.tuples(angles, angles, angles), st.tuples(coords, coords, coords)),
                min_size=1, max_size=4))
def test_markers_keep_their_frames_through_nested_transforms(chain: list) -> None:
    node: csg.Node = csg.union(csg.Box((2, 2, 2)), csg.Anchor("a", "male"), csg.Tip("foot"))
    expected = np.eye(4)
    for ang, off in chain:
        node = node.rotate(ang).translate(off)
        expected = tf.translation(off) @ tf.rotation_xyz(ang) @ expected
    found = {m.name: m for m in csg.markers(node)}
    assert set(found) == {"a", "foot"}
    assert np.allclose(found["a"].frame, expected, atol=1e-9)
    assert found["a"].gender == "male" and found["foot"].kind == "tip"


def test_markers_inside_tagged_and_cut_subtrees_are_found_with_their_tags() -> None:
    hole = csg.union(csg.Cylinder(1, 5), csg.Anchor("screw", "female")).tag(csg.VISUAL_ONLY)
    part = csg.Box((10, 10, 2)) - hole.translate((3, 0, 0))
    (m,) = csg.markers(part)
    assert m.name == "screw" and csg.VISUAL_ONLY in m.tags
    assert np.allclose(m.position_mm, (3, 0, 0))


def test_a_marker_under_a_scaling_is_rejected() -> None:
    with pytest.raises(GeometryError, match="non-rigid"):
        csg.markers(csg.Anchor("a", "male").transform(tf.scaling((2, 1, 1))))


def test_rotation_xyz_is_x_then_y_then_z() -> None:
    m = tf.rotation_xyz((90, 90, 0))
    # x first sends y to z, then y sends z to x.
    assert np.allclose(m[:3, :3] @ (0, 1, 0), (1, 0, 0), atol=1e-12)


@pytest.mark.parametrize("bad", [(0, 1, 1), (-1, 2, 2), (np.nan, 1, 1)])
def test_primitives_reject_non_positive_sizes(bad: tuple[float, float, float]) -> None:
    with pytest.raises(GeometryError):
        csg.Box(bad)


def test_default_segmentation_keeps_cylinder_volume_error_below_half_a_percent() -> None:
    for r in (1.0, 5.0, 50.0):
        v = mesh.evaluate(csg.Cylinder(r, 10)).volume_mm3
        assert abs(v / (np.pi * r * r * 10) - 1) < 0.005


def test_meshes_are_watertight_and_agree_with_trimesh_volume() -> None:
    holed = csg.Box((60, 40, 30)) - csg.Cylinder(5, 40).translate((10, 0, 0))
    part = holed + csg.Sphere(8).translate((30, 0, 0))
    m = mesh.evaluate(part)
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume == pytest.approx(m.volume_mm3, rel=1e-12)
    assert m.vertices.dtype == np.float64


def test_an_empty_result_is_an_error() -> None:
    with pytest.raises(GeometryError, match="empty"):
        mesh.evaluate(csg.Box((1, 1, 1)) - csg.Box((2, 2, 2)))
    with pytest.raises(GeometryError, match="empty"):
        mesh.evaluate(csg.union(csg.Anchor("a", "male")))


def test_a_non_manifold_mesh_is_an_error() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2]])  # one face missing: not closed
    with pytest.raises(GeometryError, match="manifold"):
        mesh.from_arrays(v, f)


def test_intersection_and_difference_volumes() -> None:
    a, b = csg.Box((10, 10, 10)), csg.Box((10, 10, 10)).translate((5, 0, 0))
    assert mesh.evaluate(a & b).volume_mm3 == pytest.approx(500)
    assert mesh.evaluate(a - b).volume_mm3 == pytest.approx(500)
    assert mesh.evaluate(a + b).volume_mm3 == pytest.approx(1500)


# ---- collision approximation ----------------------------------------------------------

def holed_plate() -> csg.Node:
    holes = csg.union(*(csg.Cylinder(1.5, 5).translate((x, 0, 0)) for x in (-10, 10)))
    screw = csg.Cylinder(2.5, 1).translate((0, 0, 1.5))
    return csg.union(csg.Box((30, 10, 2)) - holes.tag(csg.VISUAL_ONLY), screw.tag(csg.VISUAL_ONLY))


def test_the_collision_approximation_of_a_part_with_holes_has_no_hole() -> None:
    (shape,) = collision.collision_shapes(holed_plate())
    assert shape.kind == "box"
    assert shape.size_mm == pytest.approx((30 - 0.4, 10 - 0.4, 2 - 0.4))


def test_collision_shapes_keep_accumulated_transforms_and_retract() -> None:
    pose = tf.translation((5, 6, 7)) @ tf.rotation_xyz((0, 90, 0))
    node = csg.union(csg.Cylinder(4, 20), csg.Sphere(3).translate((0, 0, 10))).transform(pose)
    cyl, sph = collision.collision_shapes(node, retraction_mm=0.5)
    assert cyl.kind == "cylinder" and cyl.size_mm[:2] == pytest.approx((3.5, 19.0))
    assert np.allclose(cyl.matrix, pose)
    assert sph.kind == "sphere" and sph.size_mm[0] == pytest.approx(2.5)
    assert np.allclose(sph.matrix[:3, 3], pose[:3, 3] + pose[:3, :3] @ (0, 0, 10))


def test_no_collision_material_is_dropped_but_kept_in_the_mesh() -> None:
    node = csg.union(csg.Box((4, 4, 4)), csg.Box((4, 4, 4)).translate((10, 0, 0)).tag(
        csg.NO_COLLISION))
    assert len(collision.collision_shapes(node)) == 1
    assert mesh.evaluate(node).volume_mm3 == pytest.approx(128)


def test_axis_aligned_scaling_is_absorbed_and_shear_is_rejected() -> None:
    (s,) = collision.collision_shapes(csg.Box((1, 1, 1)).transform(tf.scaling((10, 20, 30))), 0.0)
    assert s.size_mm == pytest.approx((10, 20, 30))
    shear = np.eye(4)
    shear[0, 1] = 0.5
    with pytest.raises(GeometryError, match="shear"):
        collision.collision_shapes(csg.Box((1, 1, 1)).transform(shear))


def test_a_shape_that_vanishes_under_retraction_is_an_error() -> None:
    with pytest.raises(GeometryError, match="vanishes"):
        collision.collision_shapes(csg.Box((10, 10, 0.3)), retraction_mm=0.2)


def test_collision_shapes_lie_inside_the_solid() -> None:
    """Retracted pure shapes of a plain (detail-free) part are contained in its mesh."""
    node = csg.union(csg.Box((20, 8, 4)), csg.Cylinder(5, 4).translate((10, 0, 0)))
    for shape in collision.collision_shapes(node):
        v = mesh.evaluate(shape.as_csg() & node).volume_mm3
        assert v == pytest.approx(mesh.evaluate(shape.as_csg()).volume_mm3, rel=1e-9)
