"""Robot exports: bill of materials counts, the whole mesh, the files written."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import trimesh

from legbots_core.robot.export import bill_of_materials, export_robot, whole_mesh


def test_bill_of_materials_counts_parts_and_servos(toy_robot):
    lines = {(ln.kind, ln.description): ln for ln in bill_of_materials(toy_robot)}
    servo = next(ln for ln in lines.values() if ln.item == "Robotis XL-320")
    assert servo.count == len(toy_robot.joints) == 8
    assert servo.unit_mass_g == pytest.approx(16.7)
    assert lines[("part", "arm_u/u")].count == 4
    assert lines[("part", "toy_foot/bar")].count == 4
    assert lines[("part", "toy_body/plate")].count == 1
    total = sum(ln.count * ln.unit_mass_g for ln in lines.values())
    assert total == pytest.approx(toy_robot.mass_kg * 1e3, rel=1e-9)


def test_whole_mesh_holds_every_solid_and_moves_with_the_joints(toy_robot):
    m0 = whole_mesh(toy_robot)
    volumes = sum(toy_robot.meshes[v.mesh].volume_mm3 for link in toy_robot.links
                  for v in link.visuals)
    assert m0.volume_mm3 == pytest.approx(volumes, rel=1e-9)
    q = np.zeros(len(toy_robot.joints))
    q[-1] = 1.0
    m1 = whole_mesh(toy_robot, q)
    assert m1.volume_mm3 == pytest.approx(m0.volume_mm3, rel=1e-9)
    assert not np.allclose(m1.vertices, m0.vertices)


def test_export_writes_every_file(toy_robot, tmp_path):
    res = export_robot(toy_robot, tmp_path)
    assert len(res.parts) == sum(1 for ln in res.lines if ln.kind == "part")
    assert all(p.is_file() for p in res.parts)
    with res.bom.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(res.lines)
    mesh = trimesh.load(res.mesh)
    assert mesh.volume == pytest.approx(whole_mesh(toy_robot).volume_mm3, rel=1e-5)  # float32 STL
    assert res.urdf.is_file() and (res.urdf.parent / "meshes").is_dir()
