"""The PyBullet world: weight on the feet, effective friction, backlash play, inertias."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from legbots_core.geometry import transforms as tf
from legbots_core.robot import CompiledRobot
from legbots_core.servo import ServoBank, ServoParams
from legbots_core.sim.world import PhysicsSettings, World, lowest_point_mm, quaternion_xyzw


def hold(world: World, q: np.ndarray, steps: int, bank: ServoBank | None = None) -> ServoBank:
    bank = bank or ServoBank(ServoParams(), q)
    for _ in range(steps):
        world.apply_torques(bank.step(world.joint_angles(), q))
        world.step()
    return bank


@pytest.mark.parametrize("backlash", [False, True])
def test_a_standing_robot_puts_its_weight_on_the_ground(robot: CompiledRobot,
                                                        posture: np.ndarray,
                                                        backlash: bool) -> None:
    s = PhysicsSettings(backlash=backlash)
    with World(robot, s, posture) as w:
        bank = hold(w, posture, 1200)
        forces = []
        for _ in range(100):
            hold(w, posture, 1, bank)
            forces.append(w.ground_contact_forces()[0])
    assert np.mean(forces) == pytest.approx(robot.mass_kg * s.gravity_m_s2, rel=0.01)


@pytest.mark.parametrize("mu", [0.5, 0.3])
def test_sliding_friction_equals_the_effective_setting(robot: CompiledRobot,
                                                       posture: np.ndarray, mu: float) -> None:
    """Bullet multiplies both bodies' coefficients; the ground gets 1 so the setting is exact."""
    with World(robot, PhysicsSettings(backlash=False, friction=mu), posture) as w:
        bank = hold(w, posture, 800)
        w.push_base((0.6, 0.0, 0.0))
        ratios = []
        for _ in range(60):
            hold(w, posture, 1, bank)
            n, f = w.ground_contact_forces()
            ratios.append(np.linalg.norm(f) / n)
        assert w.base_velocity()[0][0] > 0.05, "still sliding"
    assert np.median(ratios) == pytest.approx(mu, rel=0.02)


def play_under_sinusoid(robot: CompiledRobot, posture: np.ndarray,
                        s: PhysicsSettings) -> np.ndarray:
    with World(robot, s, posture) as w:
        bank = ServoBank(ServoParams(), posture)
        plays = []
        for k in range(2000):
            q = posture + 0.4 * np.sin(2 * np.pi * 1.0 * k * 1e-3)
            w.apply_torques(bank.step(w.joint_angles(), q))
            w.step()
            plays.append(w.play_angles())
    return np.abs(np.array(plays))


def test_backlash_play_stays_within_its_bound_under_a_sinusoid(robot: CompiledRobot,
                                                               posture: np.ndarray) -> None:
    """Legs in the air, ±0.4 rad at 1 Hz on every joint: the play is used and bounded.

    Bullet's multibody joint limits are soft: when the load reverses, the link
    hits the stop and overshoots for a few steps (measured here: 99th percentile
    +1 %, worst step +24 %, whatever the ERP or solver iterations).
    """
    s = PhysicsSettings(backlash=True, backlash_rad=0.04, fixed_base=True)
    plays = play_under_sinusoid(robot, posture, s)
    half = 0.5 * s.backlash_rad
    assert np.percentile(plays, 99) <= half * 1.05
    assert plays.max() <= half * 1.3
    assert plays.max() >= half * 0.9, "the play is used: the test can fail"


def test_backlash_play_on_the_ground_overshoots_only_at_impacts(robot: CompiledRobot,
                                                                posture: np.ndarray) -> None:
    """Bullet's joint limits are soft: foot impacts push them briefly (measured max +36 %)."""
    s = PhysicsSettings(backlash=True, backlash_rad=0.04)
    plays = play_under_sinusoid(robot, posture, s)[300:]
    half = 0.5 * s.backlash_rad
    assert np.percentile(plays, 99) <= half * 1.1
    assert plays.max() <= half * 1.5
    assert plays.max() >= half * 0.9, "the play is used: the test can fail"


def test_links_carry_the_voxel_inertias(robot: CompiledRobot) -> None:
    with World(robot, PhysicsSettings(backlash=False)) as w:
        for i, link in enumerate(robot.links):
            bl = w._layout.link_of[i]
            info = pb.getDynamicsInfo(w.body, bl, physicsClientId=w._c)
            assert info[0] == pytest.approx(link.mass.mass_kg, rel=1e-12)
            assert np.allclose(sorted(info[2]), link.mass.principal()[0], rtol=1e-9)


def test_the_robot_starts_with_its_lowest_point_at_the_clearance(robot: CompiledRobot) -> None:
    with World(robot, PhysicsSettings(clearance_mm=10.0)) as w:
        pos, _ = w.base_pose()
    poses = robot.link_poses()
    low = lowest_point_mm([(sh, poses[i]) for i, link in enumerate(robot.links)
                           for sh in link.collisions])
    assert pos[2] * 1e3 + low == pytest.approx(10.0, abs=1e-4)  # Bullet keeps float32 frames


def test_quaternion_matches_pybullet() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        m = tf.rotation_xyz(rng.uniform(-180, 180, 3))[:3, :3]
        q = quaternion_xyzw(m)
        back = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
        assert np.allclose(back, m, atol=1e-12)


def test_bad_physics_settings_are_rejected() -> None:
    from legbots_core.errors import LegbotsError

    with pytest.raises(LegbotsError, match="friction"):
        PhysicsSettings(friction=-1)


def test_contact_normals_sum_what_the_per_link_queries_find(robot: CompiledRobot) -> None:
    """The per-step read against Bullet's filtered queries, on a robot that falls limp from
    its joints at 1.5 rad (its body then lies on the ground and its legs touch it)."""
    with World(robot, PhysicsSettings(backlash=False), np.full(len(robot.joints), 1.5)) as w:
        seen = 0
        for k in range(1500):
            w.apply_torques(np.zeros(w.n_joints))
            w.step()
            if k % 50:
                continue
            self_n, ground_n = w.contact_normals()
            c = w._c
            assert w.feet_on_ground() == {
                link for link in w.foot_links
                if pb.getContactPoints(w.body, w.plane, link, physicsClientId=c)}
            self_ref = sum(cp[9] for cp in pb.getContactPoints(w.body, w.body, physicsClientId=c))
            ground_ref = sum(cp[9] for link in range(pb.getNumJoints(w.body, physicsClientId=c))
                             if link not in w.foot_links
                             for cp in pb.getContactPoints(w.body, w.plane, link,
                                                           physicsClientId=c))
            ground_ref += sum(cp[9] for cp in pb.getContactPoints(w.body, w.plane, -1,
                                                                  physicsClientId=c))
            assert self_n == pytest.approx(self_ref, rel=1e-9, abs=1e-9)
            assert ground_n == pytest.approx(ground_ref, rel=1e-9, abs=1e-9)
            seen += ground_n > 0.0 and self_n > 0.0
        assert seen > 0  # it did lie on links other than its feet, and touched itself
