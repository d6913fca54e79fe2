"""arm_to_arm: two plates clamping two parallel servos' horns ``Distance`` apart (2 × female).

Each plate is a stadium: a horn cheek at the origin and one at
(``Distance``, 0, 0), joined by a 16 mm wide bar, lying on the horn faces at
z = ±[15, 15 + Thickness]. The two servos' shafts (their horns) tie the
plates into one rigid link. Female anchors ``a`` (origin) and ``b``
((``Distance``, 0, 0)) both have their Z axis along +Z; each clamped servo
lies along its anchor's +Y at the zero pose.
"""

from __future__ import annotations

from collections.abc import Mapping

from components.xl320 import CONNECTOR, HORN_FACE_MM, horn_cheek
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

RADIUS_MM = 8.0


def link_plate(distance_mm: float, radius_mm: float, thickness_mm: float) -> csg.Node:
    """Two horn cheeks ``distance_mm`` apart along +X joined by a bar, centred on z = 0."""
    r, t, d = radius_mm, thickness_mm, distance_mm
    bar = csg.Box((d, 2 * r, t)).translate((d / 2.0, 0.0, 0.0))
    return csg.union(horn_cheek(r, t), horn_cheek(r, t).translate((d, 0.0, 0.0)), bar)


def _build(p: Mapping[str, float]) -> Build:
    d, t = p["Distance"], p["Thickness"]
    zc = HORN_FACE_MM + t / 2.0
    top = link_plate(d, RADIUS_MM, t).translate((0.0, 0.0, zc))
    bottom = link_plate(d, RADIUS_MM, t).translate((0.0, 0.0, -zc))
    markers = csg.union(csg.Anchor("a", "female", CONNECTOR),
                        csg.Anchor("b", "female", CONNECTOR).transform(
                            tf.translation((d, 0.0, 0.0))))
    return Build("arm_to_arm", dict(p), parts=(Part("plate_top", top + markers),
                                               Part("plate_bottom", bottom)))


COMPONENT = Component(
    name="arm_to_arm",
    params=(
        Param("Distance", 50, 30, 200, "mm", "distance between the two clamped axes"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "plate thickness", quantum=0.1),
    ),
    build_fn=_build,
    doc="two plates clamping two parallel servos' horns Distance apart",
)
