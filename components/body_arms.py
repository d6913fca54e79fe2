"""body_arms: a star-plate body whose arms clamp the legs' servos by their horns (Legs × female).

Two star plates (z = ±[15, 15 + Thickness], resting on the horn faces) carry
a horn cheek at the end of each arm, on the circle of radius ``Size`` (grown
when the legs' servos would touch each other); a hollow spacer at the centre
ties the plates. Female anchor ``legk`` sits at azimuth 45° + (k − 1)·360°/Legs
in the mid-plane, Z axis +Z; the clamped servo's body lies along the anchor's
+Y, which points radially outwards (its X axis is tangential, clockwise).
"""

from __future__ import annotations

from collections.abc import Mapping

from components import xl320
from components._shapes import leg_azimuths, polar, ring_radius, rz, star_plate
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

RADIUS_MM = 8.0
SPACER_MAX_MM = 20.0
"""Largest outer radius of the central spacer (mm)."""


def anchor_poses(size_mm: float, legs: int) -> list[tf.Matrix]:
    """Female anchor frames, leg 1 first (Z up, Y radially outwards)."""
    r = max(size_mm, xl320.SHAFT_TO_END_MM + ring_radius(legs, xl320.BODY_MM[0] / 2.0))
    return [tf.mul(polar(r, a), rz(-90.0)) for a in leg_azimuths(legs)]


def _build(p: Mapping[str, float]) -> Build:
    size, legs, t = p["Size"], int(p["Legs"]), p["Thickness"]
    poses = anchor_poses(size, legs)
    r = tf.norm(poses[0][:3, 3])
    hub = r - xl320.HORN_RADIUS_MM - 1.0  # clear of the horns and the servo ends
    zc = xl320.HORN_FACE_MM + t / 2.0
    plates = []
    for side in (1.0, -1.0):
        cheeks = [xl320.horn_cheek(RADIUS_MM, t).transform(m) for m in poses]
        star = star_plate(min(hub, 30.0), leg_azimuths(legs), r, 2 * RADIUS_MM, t, 0.0)
        plates.append(csg.union(star, *cheeks).translate((0.0, 0.0, side * zc)))
    ro = min(hub, SPACER_MAX_MM)
    height = 2 * xl320.HORN_FACE_MM + 0.2  # sinks 0.1 mm into each plate
    spacer = csg.Cylinder(ro, height)
    bore = csg.Cylinder(ro - 2 * t, 2 * (xl320.HORN_FACE_MM + t) + 2.0)  # no closed void
    anchors = [csg.Anchor(f"leg{k}", "female", xl320.CONNECTOR).transform(m)
               for k, m in enumerate(poses, start=1)]
    shape = csg.union(csg.union(*plates, spacer) - bore, *anchors)
    return Build("body_arms", dict(p), parts=(Part("frame", shape),))


COMPONENT = Component(
    name="body_arms",
    params=(
        Param("Size", 25, 20, 150, "mm", "radius of the horn fixations"),
        Param("Legs", 4, 3, 8, "count", "number of legs"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "plate thickness", quantum=0.1),
    ),
    build_fn=_build,
    doc="star-plate body whose arms clamp the legs' servos by their horns",
)
