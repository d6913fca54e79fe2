"""The Robotis XL-320 servo model and the horn fixation every bracket uses.

docs/facts.md (Servo model): body 24 × 36 × 24 mm, output shaft 9 mm from one end,
16.7 g spread over its volume; horn and counter-horn are Ø 20 × 3 mm discs on
both sides of the shaft axis (printed density); the collision shape is the
plain box, so every detail here is tagged visual-only or no-collision.

Servo frame (used by every component that carries a servo): origin on the
shaft axis in the body's mid-plane, +Z along the shaft (horn side), the body
extending along +Y (from y = −9 to y = +27), X across its 24 mm width. The
male anchor ``shaft`` sits at that origin: a female anchor placed there by a
bracket that clamps both horns forms the joint.
"""

from __future__ import annotations

from collections.abc import Mapping

from legbots_core.component import Build, Component, Model
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

BODY_MM = (24.0, 36.0, 24.0)
"""Servo body extents along the servo frame's X, Y, Z (mm)."""
SHAFT_TO_END_MM = 9.0
"""Distance from the shaft axis to the near end of the body (mm)."""
MASS_KG = 0.0167
HORN_RADIUS_MM = 10.0
HORN_THICKNESS_MM = 3.0
HALF_WIDTH_MM = BODY_MM[2] / 2.0
"""Distance from the mid-plane to either body face carrying a horn (mm)."""
HORN_FACE_MM = HALF_WIDTH_MM + HORN_THICKNESS_MM
"""Distance from the mid-plane to the outer face of a horn (mm): where a bracket's cheek rests."""
BODY_CENTRE_Y_MM = BODY_MM[1] / 2.0 - SHAFT_TO_END_MM
HORN_SCREW_RADIUS_MM = 7.0
"""Radius of the horn's four-screw pattern (mm)."""
CONNECTOR = "xl320"


def body_shape() -> csg.Node:
    """The servo body in the servo frame, with its details (visual-only)."""
    box = csg.Box(BODY_MM).translate((0.0, BODY_CENTRE_Y_MM, 0.0))
    # Four mounting holes through the far end and the cable sockets: details only.
    far_end = BODY_MM[1] - SHAFT_TO_END_MM
    holes = [csg.Cylinder(1.0, BODY_MM[2] + 2.0).translate((x, far_end - 4.0, 0.0))
             for x in (-8.0, 8.0)]
    sockets = [csg.Box((5.0, 4.0, 6.0)).translate((x, BODY_MM[1] - SHAFT_TO_END_MM, 0.0))
               for x in (-5.5, 5.5)]
    detail = csg.union(*holes, *sockets).tag(csg.VISUAL_ONLY)
    return box - detail


def horns_shape() -> csg.Node:
    """Horn and counter-horn discs, each with a spline bore and four screw holes (details)."""
    discs = []
    for side in (1.0, -1.0):
        z = side * (HALF_WIDTH_MM + HORN_THICKNESS_MM / 2.0)
        disc = csg.Cylinder(HORN_RADIUS_MM, HORN_THICKNESS_MM).translate((0.0, 0.0, z))
        bore = csg.Cylinder(2.0, HORN_THICKNESS_MM + 1.0).translate((0.0, 0.0, z))
        screws = [csg.Cylinder(0.9, HORN_THICKNESS_MM + 1.0).translate(
            (HORN_SCREW_RADIUS_MM * cx, HORN_SCREW_RADIUS_MM * cy, z))
            for cx, cy in ((1, 0), (0, 1), (-1, 0), (0, -1))]
        discs.append(disc - csg.union(bore, *screws).tag(csg.VISUAL_ONLY))
    return csg.union(*discs).tag(csg.NO_COLLISION)


def servo_models(pose: tf.Matrix | None = None, prefix: str = "servo",
                 anchor: str = "shaft", anchor_turn_deg: float = 0.0) -> tuple[Model, Model]:
    """A servo body and its horns placed at ``pose`` (servo frame -> component frame).

    The body carries the male anchor ``anchor``, turned by ``anchor_turn_deg`` about
    the shaft (the horns are round: where the child's zero points is a choice of the
    carrying component); the horns follow it (they turn with the shaft, so they
    belong to the child link).
    """
    m = tf.identity() if pose is None else pose
    male: csg.Node = csg.Anchor(anchor, "male", CONNECTOR)
    if anchor_turn_deg:
        male = male.transform(tf.rotation_axis_angle((0, 0, 1), anchor_turn_deg))
    body = csg.union(body_shape(), male).transform(m)
    horns = horns_shape().transform(m)
    return (
        Model(prefix, body, mass_kg=MASS_KG, sku="Robotis XL-320"),
        Model(f"{prefix}_horns", horns, mass_kg=None, sku="XL-320 horn set (with the servo)",
              follows=anchor),
    )


def horn_cheek(radius_mm: float, thickness_mm: float) -> csg.Node:
    """A disc cheek that screws onto a horn, centred on the axis in the XY plane.

    The centre bore and the four screw holes of the horn pattern are tagged
    visual-only: the collision approximation keeps the plain disc.
    """
    disc = csg.Cylinder(radius_mm, thickness_mm)
    bore = csg.Cylinder(2.5, thickness_mm + 1.0)
    screws = [csg.Cylinder(1.0, thickness_mm + 1.0).translate(
        (HORN_SCREW_RADIUS_MM * cx, HORN_SCREW_RADIUS_MM * cy, 0.0))
        for cx, cy in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    return disc - csg.union(bore, *screws).tag(csg.VISUAL_ONLY)


def _build(_: Mapping[str, float]) -> Build:
    return Build("xl320", {}, models=servo_models())


COMPONENT = Component(
    name="xl320",
    params=(),
    build_fn=_build,
    doc="Robotis XL-320 servo (24x36x24 mm, 16.7 g) with horn and counter-horn",
)
