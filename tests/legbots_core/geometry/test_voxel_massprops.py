"""Voxel mass properties against closed forms, an exact mesh oracle and their own algebra."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from legbots_core.errors import GeometryError
from legbots_core.geometry import csg, massprops, mesh, voxel
from legbots_core.geometry import transforms as tf
from legbots_core.geometry.massprops import MM, MassProperties, combine, from_voxels

DENSITY = 1250.0  # kg/m³


# Fine enough that the polygon's own error (−0.02 % of a cylinder's Iz) stays out of the way.
FINE = mesh.MeshSettings(circular_segments=256)


def props(node: csg.Node, pitch: float) -> MassProperties:
    """Centre-sampled voxels (the paper's plain method)."""
    return from_voxels(voxel.voxelize(mesh.evaluate(node, FINE), pitch), density_kg_m3=DENSITY)


def column_props(node: csg.Node, pitch: float) -> MassProperties:
    """Rays integrated along their length over the voxel columns (what the compiler uses)."""
    return massprops.from_columns(voxel.column_moments(mesh.evaluate(node, FINE), pitch),
                                  density_kg_m3=DENSITY)


METHODS = {"centres": props, "columns": column_props}


def rel(a: np.ndarray | float, b: np.ndarray | float) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))))


def box_closed_form(size_mm: tuple[float, float, float]) -> tuple[float, np.ndarray]:
    a, b, c = (s * MM for s in size_mm)
    m = DENSITY * a * b * c
    return m, m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def cylinder_inertia(m: float, r: float, h: float) -> np.ndarray:
    """Solid cylinder along z about its centre: diag(x, y, z), kg·m²."""
    return np.diag([m * (3 * r * r + h * h) / 12.0] * 2 + [m * r * r / 2.0])


def holed_box() -> tuple[csg.Node, float, np.ndarray, np.ndarray]:
    """60×40×30 box with two vertical r5 holes at x=±15 and one r4 hole along x at y=12.

    The closed form subtracts ideal cylinders (parallel-axis theorem); the holes
    do not meet, so the subtraction is exact.
    """
    b = csg.Box((60, 40, 30))
    hz = csg.Cylinder(5, 40)
    hx = csg.Cylinder(4, 80).rotate((0, 90, 0)).translate((0, 12, 0))
    node = b - hz.translate((-15, 0, 0)) - hz.translate((15, 0, 0)) - hx
    # The x-hole (y=12, r=4) lies at y in [8, 16] and the z-holes at |y| <= 5: they do not
    # meet, so subtracting ideal cylinders is the exact closed form.
    m_box, i_box = box_closed_form((60, 40, 30))
    r, h = 5 * MM, 30 * MM  # z-holes: only the 30 mm inside the box count
    m_z = DENSITY * np.pi * r * r * h
    rx, hxl = 4 * MM, 60 * MM
    m_x = DENSITY * np.pi * rx * rx * hxl
    # The x cylinder's local z is world x after rotate((0, 90, 0)).
    i_xcyl_local = cylinder_inertia(m_x, rx, hxl)
    rot = tf.rotation_xyz((0, 90, 0))[:3, :3]
    i_xcyl = rot @ i_xcyl_local @ rot.T
    parts = [(m_box, np.zeros(3), np.diag(i_box)),
             (-m_z, np.array([-15 * MM, 0, 0]), -cylinder_inertia(m_z, r, h)),
             (-m_z, np.array([15 * MM, 0, 0]), -cylinder_inertia(m_z, r, h)),
             (-m_x, np.array([0, 12 * MM, 0]), -i_xcyl)]
    m = sum(p[0] for p in parts)
    com = sum(p[0] * p[1] for p in parts) / m
    inertia = np.zeros((3, 3))
    for mi, ci, ii in parts:
        d = ci - com
        inertia += ii + mi * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return node, m, com, inertia


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize(("pitch", "tol"), [(1.0, 0.01), (0.5, 0.002)])
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.31, -0.77, 0.13)])
def test_box_matches_closed_form(pitch: float, tol: float, offset: tuple[float, ...],
                                 method: str) -> None:
    size = (60.0, 40.0, 30.0)
    p = METHODS[method](csg.Box(size).translate(offset), pitch)
    m, i_diag = box_closed_form(size)
    assert rel(p.mass_kg, m) < tol
    # Centre sampling moves the COM by at most half a pitch per axis; centred, it is exact.
    com_err = np.abs(p.com - np.asarray(offset) * MM)
    assert np.all(com_err <= 0.5 * pitch * MM + 1e-12)
    if offset == (0.0, 0.0, 0.0):
        assert np.all(com_err <= tol * max(size) * MM)
    assert rel(np.diag(p.inertia), i_diag) < tol
    assert np.max(np.abs(p.inertia - np.diag(np.diag(p.inertia)))) < tol * i_diag.min()


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize(("pitch", "tol"), [(1.0, 0.01), (0.5, 0.002)])
def test_cylinder_matches_closed_form(pitch: float, tol: float, method: str) -> None:
    r, h = 12.0, 30.0
    p = METHODS[method](csg.Cylinder(r, h).translate((0.4, 0.2, -0.3)), pitch)
    m = DENSITY * np.pi * (r * MM) ** 2 * h * MM
    assert rel(p.mass_kg, m) < tol
    assert rel(np.diag(p.inertia), np.diag(cylinder_inertia(m, r * MM, h * MM))) < tol


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize(("pitch", "tol"), [(1.0, 0.01), (0.5, 0.002)])
def test_box_with_through_holes_matches_closed_form(pitch: float, tol: float,
                                                    method: str) -> None:
    """A generic placement on the lattice.

    Hole axes exactly on lattice corners are the Gauss-circle worst case: there
    the r5 holes lose 0.2 % too much at 0.5 mm (measured 0.205 %), so the part is
    placed as a real part would be, off the lattice's symmetry.
    """
    node, m, com, inertia = holed_box()
    offset = np.array([0.37, 0.21, 0.13])
    p = METHODS[method](node.translate(offset), pitch)
    assert rel(p.mass_kg, m) < tol
    assert np.all(np.abs(p.com - (com + offset * MM)) <= 0.5 * pitch * MM)  # face snapping
    assert rel(np.diag(p.inertia), np.diag(inertia)) < tol


def test_even_odd_grid_equals_trimesh_point_containment() -> None:
    """The parity grid agrees voxel for voxel with an independent inside test (ray casts)."""
    node, *_ = holed_box()
    m = mesh.evaluate(node.translate((0.1, 0.2, 0.3)))  # no voxel centre on a face
    grid = voxel.voxelize(m, 2.0)
    centres = np.stack(np.meshgrid(*(grid.axis_centres_mm(a) for a in range(3)),
                                   indexing="ij"), axis=-1).reshape(-1, 3)
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    # trimesh's contains() without rtree/embree uses its own ray tests: an independent oracle.
    inside = tm.contains(centres).reshape(grid.occupancy.shape)
    assert np.array_equal(inside, grid.occupancy)


def test_lattice_aligned_cube_has_exact_voxel_count() -> None:
    """Faces on voxel boundaries and edges through column centres are counted once."""
    grid = voxel.voxelize(mesh.evaluate(csg.Box((10, 10, 10)).translate((5, 5, 5))), 1.0)
    assert grid.count == 1000
    grid = voxel.voxelize(mesh.evaluate(csg.Box((10, 10, 10)).translate((5.5, 5.5, 5.5))), 1.0)
    assert grid.count == 1000


def test_voxel_origin_lies_on_the_global_lattice() -> None:
    grid = voxel.voxelize(mesh.evaluate(csg.Box((7, 9, 11)).translate((3.3, -2.2, 1.7))), 0.5)
    assert np.allclose(np.round(grid.origin_mm / 0.5) * 0.5, grid.origin_mm)


def test_combining_disjoint_parts_equals_voxelizing_them_together() -> None:
    a = csg.Box((20, 10, 8)).translate((-20, 3, 1))
    b = csg.Cylinder(6, 14).rotate((90, 0, 0)).translate((18, -4, 2))
    apart = combine([props(a, 1.0), props(b, 1.0)])
    together = props(csg.union(a, b), 1.0)
    assert apart.mass_kg == pytest.approx(together.mass_kg, rel=1e-12)
    assert np.allclose(apart.com, together.com, rtol=0, atol=1e-15)
    assert np.allclose(apart.inertia, together.inertia, rtol=1e-10, atol=1e-18)


def test_fixed_mass_is_spread_over_inside_voxels() -> None:
    grid = voxel.voxelize(mesh.evaluate(csg.Box((24, 36, 24))), 1.0)
    p = from_voxels(grid, total_mass_kg=0.0167)
    assert p.mass_kg == 0.0167
    _, i_diag = box_closed_form((24, 36, 24))
    m_box = DENSITY * 24 * 36 * 24 * MM**3
    assert rel(np.diag(p.inertia), i_diag * 0.0167 / m_box) < 0.01


def test_bad_mass_arguments_are_rejected() -> None:
    grid = voxel.voxelize(mesh.evaluate(csg.Box((4, 4, 4))), 1.0)
    with pytest.raises(GeometryError):
        from_voxels(grid)
    with pytest.raises(GeometryError):
        from_voxels(grid, density_kg_m3=1.0, total_mass_kg=1.0)
    with pytest.raises(GeometryError, match="pitch"):
        voxel.voxelize(mesh.evaluate(csg.Box((4, 4, 4))), 0.0)


def test_a_part_thinner_than_the_pitch_reports_no_voxels() -> None:
    grid = voxel.voxelize(mesh.evaluate(csg.Box((10, 10, 0.2)).translate((0, 0, 0.7))), 1.0)
    with pytest.raises(GeometryError, match="no voxel"):
        from_voxels(grid, density_kg_m3=DENSITY)


# ---- algebra of mass properties (hypothesis) -------------------------------------------

SHAPE = csg.Difference(csg.Box((30, 16, 10)), (csg.Cylinder(4, 12).translate((6, 2, 0)),))
BASE = props(SHAPE, 1.0)

angles = st.floats(-180, 180, allow_nan=False)
offsets = st.integers(-20, 20)


@settings(max_examples=25, deadline=None)
@given(st.tuples(offsets, offsets, offsets))
def test_translation_by_lattice_steps_moves_only_the_com(step: tuple[int, int, int]) -> None:
    moved = props(SHAPE.translate(step), 1.0)
    assert moved.mass_kg == pytest.approx(BASE.mass_kg, rel=1e-12)
    assert np.allclose(moved.com, BASE.com + np.asarray(step) * MM, rtol=0, atol=1e-12)
    assert np.allclose(moved.inertia, BASE.inertia, rtol=1e-9, atol=1e-16)


@pytest.mark.parametrize("turn", [(0, 0, 90), (90, 0, 0), (0, 90, 0), (90, 0, 90)])
def test_a_quarter_turn_rotates_the_voxel_inertia_tensor(turn: tuple[int, int, int]) -> None:
    """Quarter turns map the voxel lattice onto itself: voxelizing the turned part gives
    exactly the turned tensor (an independent check of ``transformed``)."""
    m = tf.rotation_xyz(turn)
    turned = props(SHAPE.rotate(turn), 1.0)
    base = props(SHAPE, 1.0)
    assert turned.mass_kg == pytest.approx(base.mass_kg, rel=1e-12)
    assert np.allclose(turned.inertia, base.transformed(m).inertia, rtol=1e-9, atol=1e-15)
    assert np.allclose(turned.com, base.transformed(m).com, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.tuples(angles, angles, angles), st.tuples(offsets, offsets, offsets))
def test_rigid_motion_rotates_the_inertia_tensor(ang: tuple[float, ...],
                                                 off: tuple[int, int, int]) -> None:
    m = tf.translation(np.asarray(off) * MM) @ tf.rotation_xyz(ang)
    moved = BASE.transformed(m)
    r = m[:3, :3]
    assert np.allclose(moved.inertia, r @ BASE.inertia @ r.T, rtol=1e-12, atol=1e-18)
    assert np.allclose(moved.principal()[0], BASE.principal()[0], rtol=1e-9)
    assert np.allclose(moved.com, r @ BASE.com + m[:3, 3], atol=1e-15)


@settings(max_examples=15, deadline=None)
@given(st.tuples(angles, angles, angles))
def test_a_rotated_part_keeps_its_principal_moments(ang: tuple[float, ...]) -> None:
    """Column integration at 1 mm; centre sampling aliases at 45° (4.3 % at 0.5 mm, measured)."""
    rotated = column_props(SHAPE.rotate(ang), 1.0)
    exact = column_props(SHAPE, 0.25)
    assert rel(rotated.principal()[0], exact.principal()[0]) < 0.02
    assert rel(rotated.mass_kg, exact.mass_kg) < 0.01


def test_column_moments_are_exact_along_z_for_a_tilted_slab() -> None:
    """A slab's column lengths vary linearly across each column: the midpoint rule is exact."""
    slab = csg.Box((40, 40, 2.2)).rotate((0, 20, 0))
    got = column_props(slab, 1.0)
    m = mesh.evaluate(slab)
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert rel(got.mass_kg, DENSITY * tm.volume * MM**3) < 0.005
    # Centre sampling of the same 2.2 mm slab is off by several percent.
    assert rel(props(slab, 1.0).mass_kg, DENSITY * tm.volume * MM**3) > 0.02


def test_combining_column_moments_equals_integrating_the_union() -> None:
    a = csg.Box((20, 10, 8)).translate((-20, 3, 1))
    b = csg.Cylinder(6, 14).rotate((90, 0, 0)).translate((18, -4, 2))
    apart = combine([column_props(a, 1.0), column_props(b, 1.0)])
    together = column_props(csg.union(a, b), 1.0)
    assert apart.mass_kg == pytest.approx(together.mass_kg, rel=1e-9)
    assert np.allclose(apart.inertia, together.inertia, rtol=1e-7, atol=1e-16)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 5), st.tuples(offsets, offsets, offsets)),
                min_size=1, max_size=5))
def test_mass_is_additive_and_combination_is_order_free(bodies: list) -> None:
    parts = [MassProperties.make(BASE.mass_kg * s, BASE.com + np.asarray(o) * MM,
                                 BASE.inertia * s, BASE.volume_m3 * s) for s, o in bodies]
    c = combine(parts)
    assert c.mass_kg == pytest.approx(sum(p.mass_kg for p in parts), rel=1e-12)
    rev = combine(parts[::-1])
    assert np.allclose(c.inertia, rev.inertia, rtol=1e-12, atol=1e-18)
    assert c.is_physical()


def test_voxel_inertia_agrees_with_trimesh_exact_properties() -> None:
    node, *_ = holed_box()
    m = mesh.evaluate(node)
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    tm.density = DENSITY * MM**3  # kg/mm³: trimesh keeps the mesh's units
    p = props(node, 0.5)
    assert rel(p.mass_kg, tm.mass) < 0.005
    assert np.allclose(p.com, tm.center_mass * MM, atol=0.05 * MM)
    assert rel(np.diag(p.inertia), np.diag(tm.moment_inertia) * MM**2) < 0.005


def test_is_physical_rejects_a_tensor_breaking_the_triangle_inequality() -> None:
    bad = MassProperties.make(1.0, (0, 0, 0), np.diag([1.0, 1.0, 3.0]), 1.0)
    assert not bad.is_physical()
    assert massprops.combine([BASE]).is_physical()


def _same_hits(a: voxel._Hits, b: voxel._Hits) -> None:
    for f in ("i", "j", "x", "y", "z", "sign"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), f


@pytest.mark.parametrize("name", ["body", "arm_leg", "double_u", "xl320"])
def test_the_caster_gives_the_reference_crossings_bit_for_bit(name: str) -> None:
    from components import REGISTRY
    from legbots_core.solid import DEFAULT_SETTINGS, split_placement
    from tests.legbots_core.geometry.voxel_reference import cast_reference

    for s in REGISTRY[name].build().solids:
        m = mesh.evaluate(split_placement(s)[0].shape, DEFAULT_SETTINGS.mesh)
        tri, origin, shape = voxel._prepare(m, 1.0)
        about = 0.5 * (m.vertices.min(axis=0) + m.vertices.max(axis=0))
        n = (int(shape[0]), int(shape[1]))
        for args in ((tri, origin[:2], 1.0, n, None),
                     (tri - about, origin[:2] - about[:2], 1.0, n, voxel.sample_offsets(8))):
            ref = cast_reference(*args)
            _same_hits(voxel._cast(*args), ref)  # the C caster
            _same_hits(voxel._cast_numpy(*args), ref)  # its fallback


def test_the_caster_matches_the_reference_on_triangle_soups() -> None:
    # Wide, thin and degenerate triangles, some off the grid (clipped columns).
    from tests.legbots_core.geometry.voxel_reference import cast_reference

    rng = np.random.default_rng(7)
    for scale in (0.3, 2.0, 40.0):
        tri = rng.uniform(-scale, scale, (300, 3, 3)) + 10.0
        tri[::7, 1] = tri[::7, 0]  # degenerate
        tri[::5, :, 0] = np.round(tri[::5, :, 0])  # on column boundaries
        for offs in (None, voxel.sample_offsets(8)):
            args = (tri, np.array([9.0, 8.0]), 0.5, (12, 30), offs)
            ref = cast_reference(*args)
            _same_hits(voxel._cast(*args), ref)
            _same_hits(voxel._cast_numpy(*args), ref)


def test_the_c_caster_is_built_and_used() -> None:
    # Without the kernel voxel._cast falls back to numpy silently: same bits, 10x the time.
    assert voxel._voxcast is not None, "run `make venv` (setup.py builds _voxcast)"


@pytest.mark.parametrize("name", ["body", "arm_leg", "double_u", "side_to_side", "xl320"])
def test_the_c_caster_gives_every_part_the_numpy_crossings(name: str) -> None:
    from components import REGISTRY
    from legbots_core.solid import DEFAULT_SETTINGS, split_placement

    comp = REGISTRY[name]
    shifted = {p.name: p.default + 0.37 * (p.max - p.default) for p in comp.params}
    for values in (None, shifted):
        for s in comp.build(values).solids:
            m = mesh.evaluate(split_placement(s)[0].shape, DEFAULT_SETTINGS.mesh)
            for pitch in (1.0, 0.5):
                tri, origin, shape = voxel._prepare(m, pitch)
                about = 0.5 * (m.vertices.min(axis=0) + m.vertices.max(axis=0))
                n = (int(shape[0]), int(shape[1]))
                for args in ((tri, origin[:2], pitch, n, None),
                             (tri - about, origin[:2] - about[:2], pitch, n,
                              voxel.sample_offsets(8))):
                    _same_hits(voxel._cast(*args), voxel._cast_numpy(*args))


def test_the_c_caster_past_its_kept_scratch_and_after() -> None:
    # Over 2**20 crossings: the scratch grows, is freed after the call, grows again.
    big = mesh.evaluate(csg.Box((100.0, 100.0, 10.0)))
    small = mesh.evaluate(csg.Box((3.0, 4.0, 5.0)).rotate((10, 20, 30)))
    for m, pitch in ((big, 0.07), (small, 0.5), (big, 0.07), (small, 0.5)):
        tri, origin, shape = voxel._prepare(m, pitch)
        args = (tri, origin[:2], pitch, (int(shape[0]), int(shape[1])), None)
        got = voxel._cast(*args)
        _same_hits(got, voxel._cast_numpy(*args))
        assert (len(got.z) > 2**20) == (m is big)


def test_column_moments_count_the_distinct_columns_hit() -> None:
    m = mesh.evaluate(csg.Box((7, 9, 11)).rotate((10, 20, 30)) - csg.Cylinder(2, 30))
    cm = voxel.column_moments(m, 1.0, 8)
    tri, origin, shape = voxel._prepare(m, 1.0)
    about = 0.5 * (m.vertices.min(axis=0) + m.vertices.max(axis=0))
    h = voxel._cast_numpy(tri - about, origin[:2] - about[:2], 1.0,
                          (int(shape[0]), int(shape[1])), voxel.sample_offsets(8))
    assert cm.columns == len(np.unique(h.i * int(shape[1]) + h.j)) > 0
