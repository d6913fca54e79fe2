"""Legs carried by a servo body: the shared build of bottom_leg, bottom_leg_angle and side_leg.

Each of these components carries one XL-320 at the origin in its servo frame
(male anchor ``a`` on the shaft, the horns following ``a``) and a printed leg
fixed to the servo's body. The leg is a flat :class:`~components._shapes.LegProfile`
in the servo's XY plane (the joint plane), 6 mm thick, turned by
``FixationAngle`` about a pivot on the body; the servo's body box is cut out
of the printed part so that no angle makes it cut into the servo.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from components import xl320
from components._shapes import (
    FAR_END_MM,
    HALF_X_MM,
    LEG_THICKNESS_MM,
    LegProfile,
    end_cap,
    rz,
    screw_holes,
    servo_box,
)
from legbots_core.component import Build, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

THICKNESS_MM = 2.2
Mount = Literal["bottom", "bottom_angle", "side"]


def motor_leg_params(size_a: float, size_b: float, size_c: float, size_bottom: float,
                     size_top: float, angle_range_deg: float,
                     size_a_min: float = 20.0) -> tuple[Param, ...]:
    """Leg-shape parameters (with the given defaults) and ``FixationAngle``."""
    return (
        Param("SizeA", size_a, size_a_min, 200, "mm", "fixation -> tip along the leg"),
        Param("SizeB", size_b, 8, 40, "mm", "width of the upper leg beam"),
        Param("SizeC", size_c, 5, 100, "mm", "length of the bent foot segment"),
        Param("SizeBottom", size_bottom, 4, 16, "mm",
              "width of the foot segment, diameter of the ball"),
        Param("SizeTop", size_top, 0, 40, "mm", "sideways offset of the tip (bend)"),
        Param("FixationAngle", 0, -angle_range_deg, angle_range_deg, "deg",
              "turn of the leg about its pivot, in the joint plane"),
    )


def build_motor_leg(name: str, mount: Mount, p: Mapping[str, float]) -> Build:
    """The servo, its mount and the leg for ``mount``.

    ``bottom``: the leg leaves the far end along +Y, pivot at (0, 27 + t).
    ``bottom_angle``: a foot plate lies on the far end and the leg leaves it
    sideways along −X (an L), pivot at the plate's −X end; ``SizeA`` counts
    from the servo's long axis. ``side``: a bar screwed on the +X face runs
    along the body and the leg continues along +Y from the far end's level.
    """
    t = THICKNESS_MM
    a, w, angle = p["SizeA"], p["SizeB"], p["FixationAngle"]
    fixed: list[csg.Node] = []
    if mount == "bottom":
        pivot = tf.mul(tf.translation((0.0, FAR_END_MM + t, 0.0)), rz(90.0 + angle))
        leg = LegProfile(a, w, p["SizeC"], p["SizeBottom"], p["SizeTop"], start_mm=-t)
        fixed.append(end_cap(t))
    elif mount == "bottom_angle":
        y = FAR_END_MM + t + w / 2.0
        reach = HALF_X_MM + t
        pivot = tf.mul(tf.translation((-reach, y, 0.0)), rz(180.0 + angle))
        leg = LegProfile(a - reach, w, p["SizeC"], p["SizeBottom"], p["SizeTop"])
        fixed += [end_cap(t),
                  csg.Box((2 * reach, w, LEG_THICKNESS_MM)).translate((0.0, y, 0.0)),
                  csg.Cylinder(w / 2.0, LEG_THICKNESS_MM).translate((-reach, y, 0.0))]
    else:
        x = HALF_X_MM + w / 2.0
        y0 = -xl320.SHAFT_TO_END_MM + 4.0
        pivot = tf.mul(tf.translation((x, FAR_END_MM, 0.0)), rz(90.0 + angle))
        leg = LegProfile(a, w, p["SizeC"], p["SizeBottom"], p["SizeTop"])
        bar = csg.Box((w, FAR_END_MM - y0, LEG_THICKNESS_MM)).translate(
            (x, (FAR_END_MM + y0) / 2.0, 0.0))
        holes = screw_holes([(x, y, 0.0) for y in (-5.0, FAR_END_MM - 4.0)], (1, 0, 0), w + 2.0)
        fixed += [bar - holes,
                  csg.Cylinder(w / 2.0, LEG_THICKNESS_MM).translate((x, FAR_END_MM, 0.0))]
    shape = csg.union(*fixed, leg.shape().transform(pivot)) - servo_box()
    markers = csg.Tip("tip").transform(tf.mul(pivot, leg.tip()))
    return Build(name, dict(p), parts=(Part("leg", csg.union(shape, markers)),),
                 models=xl320.servo_models(None, prefix="servo", anchor="a"))
