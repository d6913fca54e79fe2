"""u_leg_angle: a U clamp, a block on its base and a leg at an angle (female, tip).

A U fork clamps the horns at the origin (female anchor ``a``, joint axis
+Z; the clamped servo lies along +Y at the zero pose), its base's inner face
``Height`` mm out along +X. A 10 mm block on the base carries a flat leg
(:class:`components._shapes.LegProfile`, 6 mm thick, straight, 10 mm foot)
turned by ``Angle`` about Z around the block's centre P = (``Height`` +
Thickness + 5, 0, 0); the tip is P + Rz(``Angle``)·(``SizeA``, 0, 0).
"""

from __future__ import annotations

from collections.abc import Mapping

from components._shapes import LEG_THICKNESS_MM, LegProfile, rz, servo_box, u_clamp
from components.xl320 import CONNECTOR, HORN_FACE_MM
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

RADIUS_MM = 8.0
THICKNESS_MM = 2.2
BLOCK_MM = 10.0
FOOT_MM = 10.0


def _build(p: Mapping[str, float]) -> Build:
    h, angle, t = p["Height"], p["Angle"], THICKNESS_MM
    w = p["SizeB"]
    px = h + t + BLOCK_MM / 2.0
    block = csg.Box((BLOCK_MM + t, 2 * RADIUS_MM, 2 * (HORN_FACE_MM + t))).translate(
        (px - t / 2.0, 0.0, 0.0))
    pivot = tf.mul(tf.translation((px, 0.0, 0.0)), rz(angle))
    leg = LegProfile(p["SizeA"], w, p["SizeC"], FOOT_MM)
    hinge = csg.Cylinder(w / 2.0, LEG_THICKNESS_MM).translate((px, 0.0, 0.0))
    # The clamped servo's box is cut out so that no Angle or width makes the leg reach it.
    body = csg.union(u_clamp(h, RADIUS_MM, t), block, hinge, leg.shape().transform(pivot))
    shape = csg.union(
        body - servo_box(),
        csg.Anchor("a", "female", CONNECTOR),
        csg.Tip("tip").transform(tf.mul(pivot, leg.tip())),
    )
    return Build("u_leg_angle", dict(p), parts=(Part("leg", shape),))


COMPONENT = Component(
    name="u_leg_angle",
    params=(
        Param("Height", 25, 15, 150, "mm", "clamped axis -> inner face of the U base"),
        Param("Angle", 0, -60, 60, "deg", "turn of the leg about the joint axis direction"),
        Param("SizeA", 60, 30, 200, "mm", "block centre -> tip"),
        Param("SizeB", 20, 8, 40, "mm", "width of the leg beam"),
        Param("SizeC", 20, 5, 100, "mm", "length of the foot segment"),
    ),
    build_fn=_build,
    doc="U clamp with a block and a leg at an angle",
)
