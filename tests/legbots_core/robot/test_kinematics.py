"""Leg kinematics: FK against the link poses, the Jacobian, both IK methods, the workspace."""

from __future__ import annotations

import numpy as np
import pytest

from legbots_core.robot import kinematics as kin
from legbots_core.robot.model import IK_MARGIN_RAD


@pytest.fixture(scope="module")
def chains(toy_robot):
    return [kin.leg_chain(toy_robot, k) for k in range(len(toy_robot.legs))]


def test_leg_fk_equals_the_whole_robot_link_poses(toy_robot, chains):
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-1, 1, len(toy_robot.joints))
        tips = toy_robot.tip_positions(q)
        for leg, ch in zip(toy_robot.legs, chains, strict=True):
            np.testing.assert_allclose(kin.fk(ch, q[list(ch.joints)]), tips[leg.tip], atol=1e-9)


def test_jacobian_matches_finite_differences(chains):
    ch = chains[0]
    q = np.array([0.3, -0.4])
    j = kin.jacobian(ch, q)
    h = 1e-6
    fd = np.array([(kin.fk(ch, q + h * e) - kin.fk(ch, q - h * e)) / (2 * h)
                   for e in np.eye(ch.dof)]).T
    np.testing.assert_allclose(j, fd, atol=1e-5)


def test_ranges_carry_the_ik_margin(toy_robot, chains):
    ch = chains[1]
    j = toy_robot.joints[ch.joints[-1]]
    assert ch.lower_rad[-1] == pytest.approx(j.lower_rad + IK_MARGIN_RAD)
    assert ch.upper_rad[-1] == pytest.approx(j.upper_rad - IK_MARGIN_RAD)


def _reachable_cases(ch, n, seed):
    rng = np.random.default_rng(seed)
    q_true, targets = kin.sample_workspace(ch, n, rng)
    q0 = ch.clamp(q_true + rng.uniform(-0.3, 0.3, q_true.shape))
    return targets, q0


def test_fast_ik_agrees_with_the_reference_on_reachable_targets(chains):
    for k, ch in enumerate(chains):
        targets, q0 = _reachable_cases(ch, 8, seed=k)
        for t, start in zip(targets, q0, strict=True):
            q_paper = kin.ik_stochastic(ch, t, start, np.random.default_rng(0))
            q_ref = kin.ik_stochastic(ch, t, start, np.random.default_rng(0), patience=20)
            q_fast = kin.ik_dls(ch, t, start)
            assert np.linalg.norm(kin.fk(ch, q_fast) - t) < 0.01  # mm
            assert np.linalg.norm(kin.fk(ch, q_ref) - kin.fk(ch, q_fast)) < 0.5
            assert np.linalg.norm(kin.fk(ch, q_paper) - kin.fk(ch, q_fast)) < 2.0


def test_ik_respects_joint_ranges_for_unreachable_targets(chains):
    ch = chains[2]
    rng = np.random.default_rng(5)
    for _ in range(5):
        target = rng.uniform(-400, 400, 3)
        for q in (kin.ik_stochastic(ch, target, np.zeros(ch.dof), np.random.default_rng(1)),
                  kin.ik_dls(ch, target, np.zeros(ch.dof))):
            assert np.all(q >= ch.lower_rad - 1e-12) and np.all(q <= ch.upper_rad + 1e-12)


def test_stochastic_ik_is_seeded_and_never_worsens_the_error(chains):
    ch = chains[0]
    target = kin.fk(ch, np.array([0.5, -0.8]))
    start = np.array([0.0, 0.0])
    a = kin.ik_stochastic(ch, target, start, np.random.default_rng(7))
    b = kin.ik_stochastic(ch, target, start, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(kin.fk(ch, a) - target) < np.linalg.norm(kin.fk(ch, start) - target)


def test_workspace_samples_lie_within_ranges_and_on_the_fk(chains):
    ch = chains[3]
    q, pts = kin.sample_workspace(ch, 50, np.random.default_rng(2))
    assert q.shape == (50, ch.dof) and pts.shape == (50, 3)
    assert np.all(q >= ch.lower_rad) and np.all(q <= ch.upper_rad)
    np.testing.assert_allclose(pts[7], kin.fk(ch, q[7]))
    assert np.ptp(pts, axis=0).max() > 10.0
