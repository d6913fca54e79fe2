"""Self-collision check on the simulation's own world.

A robot whose links overlap when the world is built starts with Bullet pushing
them apart: contact forces explode at the first step (status ``unstable``) or
the legs stay pressed into the body for the whole episode (a large contact
impulse C). This module builds the same :class:`~legbots_core.sim.world.World`
an evaluation builds, without stepping it, and asks Bullet's narrow phase which
of the pairs the simulation collides (:func:`~legbots_core.sim.world.collision_pairs`)
overlap, at the two poses an episode goes through first:

- ``zero pose``: every joint at 0, the paper's start (docs/facts.md, Physics);
- ``posture``: the controller's first joint targets (the default gait's, or the
  given one's), where the servos bring the robot in the first tenths of a second.

Depths are Bullet's signed distances, in mm; overlaps below
:data:`MIN_DEPTH_MM` are numerical noise of touching shapes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from legbots_core.gait import gait_from_values
from legbots_core.robot.model import CompiledRobot
from legbots_core.sim.episode import Controller, SimSettings
from legbots_core.sim.world import World, collision_pairs

MIN_DEPTH_MM = 0.1
"""Overlaps shallower than this (mm) are not reported: the primitives are retracted
by 0.2 mm (docs/facts.md, Dynamics by voxels), so parts that merely touch stay below it."""

POSES = ("zero pose", "posture")
"""The poses :func:`self_check` tests, in order."""

CHECK_PITCH_MM = 4.0
"""Voxel pitch to compile a robot at for the check alone: collision shapes and joint
frames do not depend on the pitch (only mass properties do), and a coarse one
compiles faster (r01: 0.7 s at 4 mm, 1.2 s at 1 mm)."""

FIX_HINT = ("move the links clear of each other: the anchors, zero angles, offsets or "
            "joint ranges in the robot file, its parameters, or a posture that clears "
            "(z, x, y in its [gait] table)")
"""What a user can do about an overlap (``legbots corpus check`` and ``validate``)."""


@dataclass(frozen=True)
class Overlap:
    """Two links whose collision shapes interpenetrate.

    Attributes:
        pose: ``zero pose`` or ``posture``.
        link_a: name of the first link (the one nearer the base in link order).
        link_b: name of the second link.
        depth_mm: penetration depth, mm (> 0).
    """

    pose: str
    link_a: str
    link_b: str
    depth_mm: float

    def describe(self) -> str:
        """One line: ``posture: body / thigh3 13.7 mm``."""
        return f"{self.pose}: {self.link_a} / {self.link_b} {self.depth_mm:.1f} mm"


@dataclass(frozen=True)
class SelfCheck:
    """Result of :func:`self_check`.

    Attributes:
        robot: robot name.
        overlaps: every overlapping pair, zero pose first, deepest first within a pose.
        pairs: number of link pairs tested at each pose.
    """

    robot: str
    overlaps: tuple[Overlap, ...]
    pairs: int

    @property
    def ok(self) -> bool:
        """No pair overlaps."""
        return not self.overlaps

    def at(self, pose: str) -> tuple[Overlap, ...]:
        """The overlaps at one pose."""
        return tuple(o for o in self.overlaps if o.pose == pose)

    def deeper_than(self, limit_mm: float | None) -> tuple[Overlap, ...]:
        """The overlaps deeper than ``limit_mm`` (none when the limit is None)."""
        return () if limit_mm is None else tuple(o for o in self.overlaps
                                                 if o.depth_mm > limit_mm)

    def report(self, overlaps: tuple[Overlap, ...] | None = None) -> str:
        """``r21: 10 link pairs interpenetrate (posture: body / thigh1 13.1 mm, ...)``."""
        shown = self.overlaps if overlaps is None else overlaps
        plural = "s" if len(shown) != 1 else ""
        return (f"{self.robot}: {len(shown)} link pair{plural} interpenetrate ("
                + "; ".join(o.describe() for o in shown) + ")")


def overlaps_at(robot: CompiledRobot, q_rad: np.ndarray, settings: SimSettings,
                pose: str = "pose") -> tuple[Overlap, ...]:
    """Overlapping collided pairs with every joint at ``q_rad`` (n_joints,), deepest first."""
    physics = settings.physics
    pairs = collision_pairs(robot, physics)
    with World(robot, physics, np.asarray(q_rad, dtype=np.float64)) as world:
        found = world.interpenetrations(pairs, MIN_DEPTH_MM)
    names = [link.name for link in robot.links]
    out = [Overlap(pose, names[a], names[b], round(d, 3)) for a, b, d in found]
    return tuple(sorted(out, key=lambda o: -o.depth_mm))


def posture_rad(robot: CompiledRobot, gait_values: Mapping[str, float] | None = None,
                settings: SimSettings | None = None) -> np.ndarray:
    """(n_joints,) the controller's first joint targets (t = 0), rad."""
    s = settings or SimSettings()
    ctrl = Controller(robot, gait_from_values(len(robot.legs), gait_values), s.ik)
    return ctrl.targets(0.0)


def self_check(robot: CompiledRobot, gait_values: Mapping[str, float] | None = None,
               settings: SimSettings | None = None) -> SelfCheck:
    """Interpenetrating link pairs at the zero pose and at the gait's posture.

    Args:
        robot: the compiled robot.
        gait_values: controller parameters by name (missing ones take the
            controller's defaults), as given to ``simulate``.
        settings: simulation settings; their physics decide which pairs collide
            (``self_collision``, ``parent_child_collision``).

    Returns:
        The overlaps (empty when the robot is clean) and the number of pairs tested.

    Raises:
        ParameterError: a gait parameter is unknown or out of range.
    """
    s = settings or SimSettings()
    q_post = posture_rad(robot, gait_values, s)
    found = overlaps_at(robot, np.zeros(len(robot.joints)), s, POSES[0]) \
        + overlaps_at(robot, q_post, s, POSES[1])
    return SelfCheck(robot.name, found, len(collision_pairs(robot, s.physics)))
