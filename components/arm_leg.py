"""arm_leg: a leg that clamps a servo's horns and ends in a ball foot (female, tip).

A U fork clamps the horns at the origin (female anchor ``a``, joint axis +Z,
the servo frame of :mod:`components.xl320`; the clamped servo lies along +Y
at the zero pose). The fork's base plate sits 18 mm out along +X and carries
a flat leg (6 mm thick, in the XY plane) of :class:`components._shapes.LegProfile`:
a beam ``SizeB`` wide, a foot segment ``SizeC`` long and ``SizeBottom`` wide
that bends ``SizeTop`` mm towards −Y, ending in a ball foot. The tip is at
(``SizeA``, −``SizeTop``, 0): ``SizeA`` is measured from the joint axis.
"""

from __future__ import annotations

from collections.abc import Mapping

from components._shapes import LegProfile, u_clamp
from components.xl320 import CONNECTOR
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg

FORK_MM = 18.0
"""Clamped axis -> inner face of the fork's base (mm): clear of the servo and of side plates."""
RADIUS_MM = 8.0
THICKNESS_MM = 2.2


def leg_params() -> tuple[Param, ...]:
    """The leg-shape parameters shared by the leg components (defaults of arm_leg)."""
    return (
        Param("SizeA", 60, 30, 200, "mm", "joint axis (or fixation) -> tip along the leg"),
        Param("SizeB", 20, 8, 40, "mm", "width of the upper leg beam"),
        Param("SizeC", 20, 5, 100, "mm", "length of the bent foot segment"),
        Param("SizeBottom", 10, 4, 16, "mm", "width of the foot segment, diameter of the ball"),
        Param("SizeTop", 15, 0, 40, "mm", "sideways offset of the tip (bend), towards -Y"),
    )


def _build(p: Mapping[str, float]) -> Build:
    t = THICKNESS_MM
    leg = LegProfile(p["SizeA"], p["SizeB"], p["SizeC"], p["SizeBottom"], p["SizeTop"],
                     start_mm=FORK_MM + t / 2.0)
    shape = csg.union(
        u_clamp(FORK_MM, RADIUS_MM, t),
        leg.shape(),
        csg.Anchor("a", "female", CONNECTOR),
        csg.Tip("tip").transform(leg.tip()),
    )
    return Build("arm_leg", dict(p), parts=(Part("leg", shape),))


COMPONENT = Component(
    name="arm_leg",
    params=leg_params(),
    build_fn=_build,
    doc="leg clamping a servo's horns, with a bent beam and a ball foot",
)
