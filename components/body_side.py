"""body_side: a star-plate body with Legs servos lying on their side (Legs × male).

Like :mod:`components.body`, but every servo lies on its side: its shaft is
horizontal and tangential (counter-clockwise seen from +Z), its body points to
the centre and its ±X faces touch the two star plates (z = ±[12, 12 +
Thickness]). Servo ``k`` sits at azimuth 45° + (k − 1)·360°/Legs with its
shaft on the circle of radius ``Size`` + 27 (the body ends on radius ``Size``;
the radius grows when neighbouring servos, horns and clamps would touch).
Male anchor ``legk`` is servo k's shaft: its Z axis is tangential, its Y axis
points to the centre, its X axis is −Z.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from components import xl320
from components._shapes import (
    FAR_END_MM,
    frame,
    leg_azimuths,
    polar,
    ring_radius,
    servo_points,
    star_body,
)
from legbots_core.component import Build, Component, Param
from legbots_core.geometry import transforms as tf

CLAMP_HALF_SPAN_MM = 20.0
"""Half the span of a servo with its horns and a child's clamp along the shaft (mm, margin in)."""


def servo_poses(size_mm: float, legs: int) -> list[tf.Matrix]:
    """Servo frames in the body frame, leg 1 first (shaft tangential, body to the centre)."""
    inner = max(size_mm, ring_radius(legs, xl320.BODY_MM[2] / 2.0),
                CLAMP_HALF_SPAN_MM / math.sin(math.pi / legs) - FAR_END_MM)
    r = inner + FAR_END_MM
    side = frame((0, 0, -1), (-1, 0, 0))
    return [tf.mul(polar(r, a), side) for a in leg_azimuths(legs)]


def _build(p: Mapping[str, float]) -> Build:
    size, legs = p["Size"], int(p["Legs"])
    poses = servo_poses(size, legs)
    r = tf.norm(poses[0][:3, 3])
    inner = r - FAR_END_MM
    holes = servo_points(poses, [(0.0, y, 0.0) for y in (-5.0, FAR_END_MM - 4.0)])
    return star_body("body_side", p, poses, holes, min(inner + 4.0, 30.0), leg_azimuths(legs),
                     r + 5.0, xl320.BODY_MM[2] + 1.0)


COMPONENT = Component(
    name="body_side",
    params=(
        Param("Size", 30, 10, 150, "mm", "radius of the circle where the servo bodies end"),
        Param("Legs", 4, 3, 8, "count", "number of legs (servos)"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "plate thickness", quantum=0.1),
    ),
    build_fn=_build,
    doc="star-plate body with Legs servos lying on their side (horizontal shafts)",
)
