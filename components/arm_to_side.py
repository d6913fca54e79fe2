"""arm_to_side: a U clamp carrying a servo turned 90° (female ``a`` + male ``b``).

A U fork clamps a servo's horns at the origin (female anchor ``a``, joint
axis +Z; the clamped servo lies along +Y at the zero pose); its base plate's
inner face is ``FirstPart`` mm out along +X. Two plates leave the base along
+X and hold a second servo by its side faces (z = ±[12, 12 + Thickness]):
that servo's shaft is at (``Distance``, 0, 0) along +Y (turned 90° from axis
``a``), its body pointing along +X away from the base (male anchor ``b``:
X axis +Z, Y axis +X, Z axis +Y).
"""

from __future__ import annotations

from collections.abc import Mapping

from components import xl320
from components._shapes import FAR_END_MM, frame, screw_holes, u_clamp
from legbots_core.component import Build, Component, Param, Part
from legbots_core.errors import GeometryError
from legbots_core.geometry import csg

RADIUS_MM = 8.0
PLATE_WIDTH_MM = 20.0
"""Width of the side plates along Y (mm): clear of the carried servo's horns (|y| ≥ 12)."""


def _build(p: Mapping[str, float]) -> Build:
    first, dist, t = p["FirstPart"], p["Distance"], p["Thickness"]
    body_start = dist - xl320.SHAFT_TO_END_MM
    if body_start < first + t + 0.5:
        raise GeometryError(f"Distance {dist:g} leaves no room for the servo behind a "
                            f"{first:g} mm clamp (need Distance >= FirstPart + Thickness + 9.5)")
    x0, x1 = first, dist + FAR_END_MM
    b_pose = frame((0, 0, 1), (1, 0, 0), (dist, 0.0, 0.0))
    plates = []
    for s in (1.0, -1.0):
        z = s * (xl320.HALF_WIDTH_MM + t / 2.0)
        plates.append(csg.Box((x1 - x0, PLATE_WIDTH_MM, t)).translate(((x0 + x1) / 2.0, 0.0, z)))
    holes = screw_holes([(dist + x, y, 0.0) for x in (-5.0, FAR_END_MM - 4.0) for y in (-6., 6.)],
                        (0, 0, 1), 2 * (xl320.HALF_WIDTH_MM + t) + 2.0)
    shape = csg.union(
        u_clamp(first, RADIUS_MM, t),
        csg.union(*plates) - holes,
        csg.Anchor("a", "female", xl320.CONNECTOR),
    )
    models = xl320.servo_models(b_pose, prefix="servo_b", anchor="b")
    return Build("arm_to_side", dict(p), parts=(Part("bracket", shape),), models=models)


COMPONENT = Component(
    name="arm_to_side",
    params=(
        Param("FirstPart", 17, 13, 30, "mm", "clamped axis -> inner face of the U base"),
        Param("Distance", 45, 30, 200, "mm", "clamped axis -> shaft of the carried servo"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "wall thickness", quantum=0.1),
    ),
    build_fn=_build,
    doc="U clamp carrying a servo turned 90 degrees",
)
