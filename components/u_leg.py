"""u_leg: a U that clamps a servo's horns and touches the ground with its base (female, tip).

A U fork clamps the horns at the origin (female anchor ``a``, joint axis
+Z; the clamped servo lies along +Y at the zero pose); the outer face of its
base plate is ``Height`` mm out along +X, and the tip is the centre of that
face, (``Height``, 0, 0). Walls are 2.2 mm, cheeks 8 mm in radius.
"""

from __future__ import annotations

from collections.abc import Mapping

from components._shapes import u_clamp
from components.xl320 import CONNECTOR
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg

RADIUS_MM = 8.0
THICKNESS_MM = 2.2


def _build(p: Mapping[str, float]) -> Build:
    h, t = p["Height"], THICKNESS_MM
    shape = csg.union(
        u_clamp(h - t, RADIUS_MM, t),
        csg.Anchor("a", "female", CONNECTOR),
        csg.Tip("tip").translate((h, 0.0, 0.0)),
    )
    return Build("u_leg", dict(p), parts=(Part("u", shape),))


COMPONENT = Component(
    name="u_leg",
    params=(Param("Height", 15, 15, 200, "mm", "clamped axis -> outer face of the base (tip)"),),
    build_fn=_build,
    doc="U clamping a servo's horns; the base is the foot",
)
