"""block: two servos tied end to end with perpendicular shafts (2 × male, 2 DOF).

Servo ``a`` sits at the origin in its servo frame (male anchor ``a``, shaft
+Z). Servo ``b`` continues along +Y, far end against far end with a
``Thickness`` wall between them, turned so that its shaft is along +X: male
anchor ``b`` at (0, 54 + Thickness, 0) with X axis +Z, Y axis −Y, Z axis +X.
A printed square sleeve (walls ``Thickness`` thick, 12 mm over each servo)
holds both far ends, clear of both horn sets.
"""

from __future__ import annotations

from collections.abc import Mapping

from components import xl320
from components._shapes import FAR_END_MM, HALF_X_MM, frame, screw_holes
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg

GRIP_MM = 12.0
"""Length of sleeve over each servo's far end (mm): the horns end 10 mm from the shaft."""


def _build(p: Mapping[str, float]) -> Build:
    t = p["Thickness"]
    y0, y1 = FAR_END_MM - GRIP_MM, FAR_END_MM + t + GRIP_MM
    yc, length = (y0 + y1) / 2.0, y1 - y0
    w = 2 * HALF_X_MM + 2 * t
    walls = [csg.Box((t, length, 2 * HALF_X_MM)).translate((s * (HALF_X_MM + t / 2.0), yc, 0.0))
             for s in (1.0, -1.0)]
    walls += [csg.Box((w, length, t)).translate((0.0, yc, s * (HALF_X_MM + t / 2.0)))
              for s in (1.0, -1.0)]
    walls.append(csg.Box((w, t, w)).translate((0.0, FAR_END_MM + t / 2.0, 0.0)))
    holes = screw_holes([(0.0, y, z) for y in (FAR_END_MM - 4.0, FAR_END_MM + t + 4.0)
                         for z in (-8.0, 8.0)], (1, 0, 0), w + 2.0)
    sleeve = csg.union(*walls) - holes
    b_pose = frame((0, 0, 1), (0, -1, 0), (0.0, 2 * FAR_END_MM + t, 0.0))
    models = (*xl320.servo_models(None, prefix="servo_a", anchor="a"),
              *xl320.servo_models(b_pose, prefix="servo_b", anchor="b"))
    return Build("block", dict(p), parts=(Part("sleeve", sleeve),), models=models)


COMPONENT = Component(
    name="block",
    params=(Param("Thickness", 2.2, 2.2, 5, "mm", "wall thickness", quantum=0.1),),
    build_fn=_build,
    doc="two servos tied end to end with perpendicular shafts (2 DOF)",
)
