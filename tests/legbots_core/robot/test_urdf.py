"""URDF export: PyBullet round trip of masses and principal inertias, yourdfpy parse."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as p
import pytest
import yourdfpy

from legbots_core.geometry import transforms as tf
from legbots_core.geometry.massprops import MassProperties
from legbots_core.robot import CompiledRobot
from legbots_core.robot.urdf import UrdfError, rpy, to_urdf, write_urdf


def pybullet_dynamics(urdf_path) -> dict[str, tuple[float, np.ndarray, tuple]]:
    """link name -> (mass, local inertia diagonal, joint limits) as PyBullet loads them."""
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(urdf_path), flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        out = {}
        base = p.getBodyInfo(body, physicsClientId=cid)[0].decode()
        d = p.getDynamicsInfo(body, -1, physicsClientId=cid)
        out[base] = (d[0], np.array(d[2]), ())
        for j in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, j, physicsClientId=cid)
            d = p.getDynamicsInfo(body, j, physicsClientId=cid)
            out[info[12].decode()] = (d[0], np.array(d[2]), (info[8], info[9], info[10], info[11]))
        return out
    finally:
        p.disconnect(cid)


def check_round_trip(robot: CompiledRobot, urdf_path) -> None:
    loaded = pybullet_dynamics(urdf_path)
    assert set(loaded) == {link.name for link in robot.links}
    for k, link in enumerate(robot.links):
        mass, diag, limits = loaded[link.name]
        moments, _ = link.mass.principal()
        assert mass == pytest.approx(link.mass.mass_kg, rel=1e-9)
        np.testing.assert_allclose(diag, moments, rtol=1e-9)
        if k:
            j = robot.joints[k - 1]
            assert limits == pytest.approx((j.lower_rad, j.upper_rad, j.effort_nm,
                                            j.velocity_rad_s), rel=1e-12)


def test_pybullet_loads_masses_and_principal_inertias(toy_robot, tmp_path):
    check_round_trip(toy_robot, write_urdf(toy_robot, tmp_path))


def test_yourdfpy_parses_links_joints_and_meshes(toy_robot, tmp_path):
    path = write_urdf(toy_robot, tmp_path)
    u = yourdfpy.URDF.load(str(path), mesh_dir=str(tmp_path))
    assert {lk.name for lk in u.robot.links} == {lk.name for lk in toy_robot.links}
    assert len(u.robot.joints) == len(toy_robot.joints)
    assert all(j.type == "revolute" for j in u.robot.joints)
    for v in toy_robot.links[0].visuals:
        assert (tmp_path / "meshes" / f"{v.mesh}.stl").is_file()


def test_rpy_reproduces_the_rotation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = tf.rotation_xyz(rng.uniform(-180, 180, 3))[:3, :3]
        roll, pitch, yaw = rpy(r)
        back = tf.rotation_xyz(np.degrees([roll, pitch, yaw]))[:3, :3]
        np.testing.assert_allclose(back, r, atol=1e-12)
    gimbal = tf.rotation_xyz((10.0, 90.0, 0.0))[:3, :3]
    back = tf.rotation_xyz(np.degrees(rpy(gimbal)))[:3, :3]
    np.testing.assert_allclose(back, gimbal, atol=1e-9)


def test_an_unphysical_tensor_is_refused(toy_robot):
    bad = MassProperties.make(0.01, (0, 0, 0), np.diag([1e-6, 1e-6, 3e-6]), 1e-6)
    links = (dataclasses.replace(toy_robot.links[0], mass=bad), *toy_robot.links[1:])
    broken = dataclasses.replace(toy_robot, links=links)
    with pytest.raises(UrdfError, match="link 'body': inertia tensor is not physical"):
        to_urdf(broken)


def test_joint_origins_and_axes_are_written(toy_robot):
    text = to_urdf(toy_robot)
    assert text.count('<joint ') == len(toy_robot.joints)
    assert text.count('<axis xyz="0 0 1"/>') == len(toy_robot.joints)
    assert f'velocity="{4 * math.pi!r}"' in text
