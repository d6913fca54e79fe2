"""A candidate whose start intersects itself is infeasible and costs no simulation."""

from __future__ import annotations

import time

import numpy as np
import pytest

from legbots_core.robot import CompiledRobot
from legbots_core.scores import Status, penalty
from legbots_core.sim.episode import SimSettings, simulate, start_overlap, task
from legbots_core.sim.selfcheck import self_check
from legbots_core.sim.world import World
from tests.legbots_core.sim.conftest import TOY_GAIT

SHORT = task("walk", 0.2)
DEEP = {**TOY_GAIT, "x": 0.2, "y": 0.2, "z": 20.0}  # body / foot2 25.6 mm at the posture
DEEPER_THAN_LIMIT = {**TOY_GAIT, "x": 0.4, "y": 0.4, "z": 20.0}  # body / foot3 16.0 mm


def test_a_posture_inside_the_body_is_infeasible_with_no_step(robot: CompiledRobot) -> None:
    res = simulate(robot, DEEP, SHORT)
    deepest = self_check(robot, DEEP).overlaps
    assert res.status is Status.INFEASIBLE
    assert res.terms["steps"] == 0.0 and res.terms["sim_time_s"] == 0.0
    assert res.terms["overlap_depth_mm"] == pytest.approx(deepest[0].depth_mm, abs=1e-3)
    limit = SimSettings().max_start_overlap_mm
    assert limit is not None
    assert res.terms["overlap_pairs"] == sum(o.depth_mm > limit for o in deepest)
    assert res.score == penalty(Status.INFEASIBLE, depth_mm=res.terms["overlap_depth_mm"])


def test_a_deeper_overlap_ranks_worse(robot: CompiledRobot) -> None:
    deep, deeper = simulate(robot, DEEPER_THAN_LIMIT, SHORT), simulate(robot, DEEP, SHORT)
    assert deep.status is deeper.status is Status.INFEASIBLE
    assert deep.terms["overlap_depth_mm"] < deeper.terms["overlap_depth_mm"]
    assert deep.score < deeper.score


def test_the_check_can_be_turned_off(robot: CompiledRobot) -> None:
    res = simulate(robot, DEEP, SHORT, SimSettings(max_start_overlap_mm=None))
    assert res.status is not Status.INFEASIBLE
    assert res.terms["steps"] == 200.0


def test_a_clean_robot_simulates_as_it_would_without_the_check(robot: CompiledRobot) -> None:
    on = simulate(robot, TOY_GAIT, SHORT)
    off = simulate(robot, TOY_GAIT, SHORT, SimSettings(max_start_overlap_mm=None))
    assert on.status is Status.OK
    assert on.score == off.score and dict(on.terms) == dict(off.terms)


def test_the_check_leaves_the_world_at_its_start_and_costs_milliseconds(
        robot: CompiledRobot, posture: np.ndarray) -> None:
    s = SimSettings(max_start_overlap_mm=0.0)
    q0 = np.zeros(len(robot.joints))
    with World(robot, s.physics, q0) as world:
        before = world.link_poses()
        t0 = time.perf_counter()
        start_overlap(world, s, q0, posture + 1.0)
        took = time.perf_counter() - t0
        assert np.array_equal(world.link_poses(), before)
        assert np.array_equal(world.joint_angles(), q0)
    assert took < 0.05


def test_a_negative_limit_is_rejected() -> None:
    with pytest.raises(Exception, match="max_start_overlap_mm"):
        SimSettings(max_start_overlap_mm=-1.0)
