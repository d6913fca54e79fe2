"""The self-collision check asks the simulation's own world (legbots_core.sim.selfcheck)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from legbots_core.robot import CompiledRobot
from legbots_core.sim.episode import SimSettings
from legbots_core.sim.selfcheck import POSES, overlaps_at, self_check
from legbots_core.sim.world import PhysicsSettings, World, collision_pairs
from tests.legbots_core.sim.conftest import TOY_GAIT

PARENT_CHILD = SimSettings(physics=PhysicsSettings(parent_child_collision=True))


def bent(robot: CompiledRobot) -> np.ndarray:
    """Hip 1 turned 1 rad: its leg swings into the body plate (and its U into the servo)."""
    q = np.zeros(len(robot.joints))
    q[0] = 1.0
    return q


def test_the_toy_is_clean_at_its_zero_pose_and_posture(robot: CompiledRobot) -> None:
    res = self_check(robot, TOY_GAIT)
    assert res.ok and res.overlaps == ()
    assert res.pairs == len(collision_pairs(robot, PhysicsSettings())) > 0


def test_a_leg_bent_into_the_body_is_reported_with_its_depth(robot: CompiledRobot) -> None:
    found = overlaps_at(robot, bent(robot), SimSettings(), "bent")
    assert [(o.pose, o.link_a, o.link_b) for o in found][:1] == [("bent", "body", "foot1")]
    assert found[0].depth_mm > 5.0
    assert [o.depth_mm for o in found] == sorted((o.depth_mm for o in found), reverse=True)


def test_the_reported_pairs_are_the_ones_the_simulation_pushes_apart(
        robot: CompiledRobot) -> None:
    settings = PhysicsSettings()
    with World(robot, settings, bent(robot)) as world:
        world.step()
        self_n, _ = world.contact_normals()
    assert self_n > 0.0
    assert overlaps_at(robot, bent(robot), SimSettings(physics=replace(
        settings, self_collision=False))) == ()


def test_parent_and_child_do_not_collide_by_default(robot: CompiledRobot) -> None:
    joined = {(j.parent, j.child) for j in robot.joints}
    assert joined.isdisjoint(collision_pairs(robot, PhysicsSettings()))
    assert joined <= set(collision_pairs(robot, PARENT_CHILD.physics))
    default = {(o.link_a, o.link_b) for o in overlaps_at(robot, bent(robot), SimSettings())}
    both = {(o.link_a, o.link_b) for o in overlaps_at(robot, bent(robot), PARENT_CHILD)}
    assert ("body", "hip1") in both - default


def test_parent_child_contacts_follow_the_setting(robot: CompiledRobot) -> None:
    """Hip 1 turned 1.5 rad: only its U bracket overlaps its own servo in the body."""
    q = np.zeros(len(robot.joints))
    q[0] = 1.5
    assert overlaps_at(robot, q, SimSettings()) == ()
    forces = []
    for on in (False, True):
        with World(robot, PhysicsSettings(parent_child_collision=on), q) as w:
            w.step()
            forces.append(w.contact_normals()[0])
    assert forces[0] == 0.0 < forces[1]


def test_the_check_covers_both_poses_in_order(robot: CompiledRobot) -> None:
    deep = {**TOY_GAIT, "z": 0.0, "x": 0.2, "y": 0.2}
    res = self_check(robot, deep)
    assert POSES == ("zero pose", "posture")
    assert res.at("zero pose") == ()
    assert all(o.pose == "posture" for o in res.overlaps)
