"""The rectangular bodies (square_body, square_body_side): two rows of servos between two plates.

Legs/2 servos stand in each row, ``LegsSpacing`` apart along X (the body's
length is spacing·(Legs/2 − 1) + 24 mm); the rows' shafts are ``Width``
apart along Y and every servo's body points outwards (±Y), so the two rows
never touch. Anchors share their servo's frame; with ``Outward = 1`` each
anchor's X axis points away from the body's middle along X instead (forward at
the front, backward at the rear: the rear-left and front-right anchors turn
180° about their shafts). Two rectangular plates sandwich the servo bodies at z = ±[12,
12 + Thickness]. Legs are numbered counter-clockwise seen from +Z, starting
front-left (+X, +Y): down the left row towards −X, then up the right row.
"""

from __future__ import annotations

from collections.abc import Mapping

from components import xl320
from components._shapes import (
    FAR_END_MM,
    HORN_CLEARANCE_MM,
    frame,
    rz,
    screw_holes,
    servo_points,
)
from legbots_core.component import Build, Model, Param, Part
from legbots_core.errors import GeometryError
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

MIN_SPACING_MM = {False: 30.0, True: 40.0}
"""Smallest spacing actually used (mm): servos, horns and clamps side by side."""


def square_params(width: float, spacing: float, thickness: bool) -> tuple[Param, ...]:
    """Width, LegsSpacing, Legs (and Thickness when ``thickness``)."""
    params: tuple[Param, ...] = (
        Param("Width", width, 20, 200, "mm", "distance between the two rows of shafts"),
        Param("LegsSpacing", spacing, 20, 350, "mm",
              "distance between neighbouring shafts of a row (at least 30/40 mm is used)"),
        Param("Legs", 4, 4, 8, "count", "number of legs (even)"),
    )
    if thickness:
        params += (Param("Thickness", 2.2, 2.2, 5, "mm", "plate thickness", quantum=0.1),
                   Param("Outward", 0, 0, 1, "count",
                         "1: every anchor's X points away from the middle along X"))
    return params


def servo_poses(width_mm: float, spacing_mm: float, legs: int, side: bool) -> list[tf.Matrix]:
    """Servo frames in the body frame, leg 1 (front-left) first, counter-clockwise.

    ``side``: shafts horizontal along ±X (square_body_side); otherwise along +Z.
    """
    if legs % 2:
        raise GeometryError(f"a rectangular body needs an even number of legs, got {legs}")
    n = legs // 2
    spacing = max(spacing_mm, MIN_SPACING_MM[side])
    half = spacing * (n - 1) / 2.0
    turn = frame((0, 0, -1), (0, 1, 0)) if side else tf.identity()
    left = [tf.mul(tf.translation((half - i * spacing, width_mm / 2.0, 0.0)), turn)
            for i in range(n)]
    right = [tf.mul(tf.mul(tf.translation((-half + i * spacing, -width_mm / 2.0, 0.0)), rz(180.0)),
                    turn) for i in range(n)]
    return left + right


def build_square(name: str, p: Mapping[str, float], side: bool) -> Build:
    """Plates, servos and male anchors ``leg1``..``legN`` of a rectangular body."""
    w, legs = p["Width"], int(p["Legs"])
    t = p.get("Thickness", 2.2)
    poses = servo_poses(w, p["LegsSpacing"], legs, side)
    length = 2 * abs(float(poses[0][0, 3])) + xl320.BODY_MM[0]
    span = w + 2 * FAR_END_MM
    holes = servo_points(poses, [(x, FAR_END_MM - 4.0, 0.0) for x in (-8.0, 8.0)]
                         if not side else [(0.0, y, 0.0) for y in (-5.0, FAR_END_MM - 4.0)])
    parts = []
    for pname, s in (("top", 1.0), ("bottom", -1.0)):
        z = s * (xl320.HALF_WIDTH_MM + t / 2.0)
        plate: csg.Node = csg.Box((length, span, t)).translate((0.0, 0.0, z))
        if not side:  # keep the horn levels free around each vertical shaft
            plate = plate - csg.union(*(
                csg.Cylinder(HORN_CLEARANCE_MM, t + 2.0).translate((m[0, 3], m[1, 3], z))
                for m in poses))
        parts.append(Part(pname, plate - screw_holes([(x, y, z) for x, y, _ in holes],
                                                      (0, 0, 1), t + 2.0)))
    models: list[Model] = []
    for k, m in enumerate(poses, start=1):
        # Outward: every anchor's X points away from the body's middle along X (front
        # legs forward, rear legs back), so chains that start along X leave the body
        # instead of crossing it (legs 2 and 4 of r22 did).
        inward = float(m[0, 3]) * float(m[0, 0]) < 0.0
        turn = 180.0 if inward and p.get("Outward", 0) else 0.0
        models.extend(xl320.servo_models(m, prefix=f"servo{k}", anchor=f"leg{k}",
                                         anchor_turn_deg=turn))
    return Build(name, dict(p), parts=tuple(parts), models=tuple(models))
