"""side_to_side: two servos end to end, tied by two side plates (2 × male).

Servo ``a`` sits at the origin in its own servo frame (male anchor ``a``,
shaft +Z); servo ``b`` sits ``Size`` mm further along +Y, turned 180° about Z
(male anchor ``b`` at (0, ``Size``, 0), shaft +Z, its Y axis along −Y), so the
two bodies face each other and both shafts are at the outer ends. Two plates
screwed on the servos' ±X faces (x = ±[12, 12 + Thickness]) tie them; they
reach ``HolesToBorder`` mm beyond the outermost screw holes (4 mm from each
servo's shaft end) and stay clear of the horns (|z| ≤ 10 mm).
"""

from __future__ import annotations

from collections.abc import Mapping

from components import xl320
from components._shapes import HALF_X_MM, rz, screw_holes
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

PLATE_HEIGHT_MM = 20.0
"""Height of the side plates along Z (mm): below the horn levels (|z| ≥ 12)."""


def _build(p: Mapping[str, float]) -> Build:
    size, border, t = p["Size"], p["HolesToBorder"], p["Thickness"]
    end_hole = xl320.SHAFT_TO_END_MM - 4.0  # holes 4 mm from the shaft ends
    y0, y1 = -end_hole - border, size + end_hole + border
    hole_y = (-end_hole, 23.0, size - 23.0, size + end_hole)
    parts = []
    for name, side in (("plate_left", 1.0), ("plate_right", -1.0)):
        x = side * (HALF_X_MM + t / 2.0)
        plate = csg.Box((t, y1 - y0, PLATE_HEIGHT_MM)).translate((x, (y0 + y1) / 2.0, 0.0))
        holes = screw_holes([(x, y, z) for y in hole_y for z in (-6.0, 6.0)], (1, 0, 0),
                            t + 2.0)
        parts.append(Part(name, plate - holes))
    b_pose = tf.mul(tf.translation((0.0, size, 0.0)), rz(180.0))
    models = (*xl320.servo_models(None, prefix="servo_a", anchor="a"),
              *xl320.servo_models(b_pose, prefix="servo_b", anchor="b"))
    return Build("side_to_side", dict(p), parts=tuple(parts), models=models)


COMPONENT = Component(
    name="side_to_side",
    params=(
        Param("Size", 65, 55, 200, "mm", "distance between the two shafts"),
        Param("HolesToBorder", 5, 2, 20, "mm", "plate margin beyond the outermost screw holes"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "plate thickness", quantum=0.1),
    ),
    build_fn=_build,
    doc="two servos end to end tied by side plates (2 DOF chain link)",
)
