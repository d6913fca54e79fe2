"""body: the star-plate body, Legs servos with vertical shafts between two plates (Legs × male).

Legs XL-320 servos stand in the body's mid-plane (z = 0) with their shafts
along +Z, their bodies pointing to the centre: servo ``k`` (1-based) sits at
azimuth 45° + (k − 1)·360°/Legs, its shaft at radius ``Size`` + 27 (the body
ends on a circle of radius ``Size``; the radius grows when more legs would
make neighbouring servos touch). Two star plates sandwich the servo bodies
(z ∈ ±[12, 12 + Thickness]); their arms (1 mm wider than a servo) stop
11 mm short of each shaft so the horns and the child's clamp turn freely.
Male anchor ``legk`` is servo k's shaft (servo frame of :mod:`components.xl320`).
"""

from __future__ import annotations

from collections.abc import Mapping

from components import xl320
from components._shapes import (
    FAR_END_MM,
    HORN_CLEARANCE_MM,
    leg_azimuths,
    polar,
    ring_radius,
    rz,
    servo_points,
    star_body,
)
from legbots_core.component import Build, Component, Param
from legbots_core.geometry import transforms as tf


def servo_poses(size_mm: float, legs: int) -> list[tf.Matrix]:
    """Servo frames in the body frame, leg 1 first (shaft +Z, body pointing to the centre)."""
    inner = max(size_mm, ring_radius(legs, xl320.BODY_MM[0] / 2.0))
    r = inner + FAR_END_MM
    return [tf.mul(polar(r, a), rz(90.0)) for a in leg_azimuths(legs)]


def _build(p: Mapping[str, float]) -> Build:
    size, legs = p["Size"], int(p["Legs"])
    poses = servo_poses(size, legs)
    r = tf.norm(poses[0][:3, 3])
    inner = r - FAR_END_MM
    holes = servo_points(poses, [(x, FAR_END_MM - 4.0, 0.0) for x in (-8.0, 8.0)])
    return star_body("body", p, poses, holes, min(inner + 4.0, 30.0), leg_azimuths(legs),
                     r - HORN_CLEARANCE_MM, xl320.BODY_MM[0] + 1.0)


COMPONENT = Component(
    name="body",
    params=(
        Param("Size", 20, 10, 150, "mm", "radius of the circle where the servo bodies end"),
        Param("Legs", 4, 3, 8, "count", "number of legs (servos)"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "plate thickness", quantum=0.1),
    ),
    build_fn=_build,
    doc="star-plate body: Legs servos with vertical shafts between two plates",
)
