"""Shared geometry for the XL-320 component library (servo frame, mm, degrees).

Every helper works in the servo frame of :mod:`components.xl320` (shaft on Z
at the origin, body along +Y from y = −9 to y = +27, X across) unless it says
otherwise. Screw holes are visual-only details; clearance cuts that keep a
printed part out of a servo are real cuts (tagged nothing), so the collision
approximation keeps the plain base shape, on the solid side.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from components import xl320
from components.arm_u import u_fork
from components.xl320 import (
    BODY_CENTRE_Y_MM,
    BODY_MM,
    HALF_WIDTH_MM,
    HORN_FACE_MM,
    SHAFT_TO_END_MM,
)
from legbots_core.component import Build, Model, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

HALF_X_MM = BODY_MM[0] / 2.0
"""Half the servo's width across X (mm)."""
FAR_END_MM = BODY_MM[1] - SHAFT_TO_END_MM
"""y of the servo's far end ("bottom", opposite the shaft), mm."""
HORN_CLEARANCE_MM = 11.0
"""Radius kept free of printed material around a shaft at the horn levels (horn Ø 20 + 1 mm)."""
LEG_THICKNESS_MM = 6.0
"""Thickness of printed leg bars, across their plane (mm)."""
SCREW_RADIUS_MM = 1.0
"""Radius of the M2 screw holes (visual-only details), mm."""


def frame(x_axis: Sequence[float], y_axis: Sequence[float],
          origin: Sequence[float] = (0.0, 0.0, 0.0)) -> tf.Matrix:
    """A rigid pose from its X and Y axes (unit, orthogonal) and origin; Z = X × Y.

    Returns:
        (4, 4) pose.
    """
    x = np.asarray(x_axis, dtype=np.float64)
    y = np.asarray(y_axis, dtype=np.float64)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, y, np.cross(x, y)
    m[:3, 3] = np.asarray(origin, dtype=np.float64)
    return m


def rz(angle_deg: float) -> tf.Matrix:
    """Rotation about Z (degrees)."""
    return tf.rotation_axis_angle((0, 0, 1), angle_deg)


def servo_box(margin_mm: float = 0.0) -> csg.Node:
    """The servo's plain body box in the servo frame, grown by ``margin_mm`` on every side."""
    m = 2.0 * margin_mm
    return csg.Box((BODY_MM[0] + m, BODY_MM[1] + m, BODY_MM[2] + m)).translate(
        (0.0, BODY_CENTRE_Y_MM, 0.0))


def screw_holes(points_mm: Sequence[Sequence[float]], axis: Sequence[float],
                length_mm: float) -> csg.Node:
    """Screw holes (visual-only) through ``points_mm``, along ``axis``, ``length_mm`` long."""
    z = np.array([0.0, 0.0, 1.0])
    a = np.asarray(axis, dtype=np.float64)
    a = a / tf.norm(a)
    c = np.cross(z, a)
    if tf.norm(c) < 1e-12:
        rot = tf.identity() if a[2] > 0 else tf.rotation_axis_angle((1, 0, 0), 180.0)
    else:
        angle = math.degrees(math.acos(float(np.clip(tf.dot(z, a), -1.0, 1.0))))
        rot = tf.rotation_axis_angle(c.tolist(), angle)
    holes = [csg.Cylinder(SCREW_RADIUS_MM, length_mm).transform(tf.mul(tf.translation(p), rot))
             for p in points_mm]
    return csg.union(*holes).tag(csg.VISUAL_ONLY)


def end_cap(thickness_mm: float, depth_mm: float = 12.0) -> csg.Node:
    """A sleeve around the servo's far end: four side walls ``depth_mm`` long and an end wall.

    In the servo frame: side walls hug the body's ±X and ±Z faces from
    y = 27 − ``depth_mm`` to the end wall at y ∈ [27, 27 + ``thickness_mm``].
    The walls stay ``depth_mm`` ≤ 16 away from the horns (they reach y ≤ 10).
    Mounting-screw holes through the ±X walls are visual-only.
    """
    t, d = thickness_mm, depth_mm
    w = BODY_MM[0] + 2 * t
    yc = FAR_END_MM - d / 2.0
    walls = [
        csg.Box((t, d, BODY_MM[2])).translate((s * (HALF_X_MM + t / 2.0), yc, 0.0))
        for s in (1.0, -1.0)
    ] + [
        csg.Box((w, d, t)).translate((0.0, yc, s * (HALF_WIDTH_MM + t / 2.0)))
        for s in (1.0, -1.0)
    ]
    end = csg.Box((w, t, w)).translate((0.0, FAR_END_MM + t / 2.0, 0.0))
    holes = screw_holes([(0.0, FAR_END_MM - 4.0, z) for z in (-8.0, 8.0)], (1, 0, 0),
                        w + 2.0)
    return csg.union(*walls, end) - holes


@dataclass(frozen=True)
class LegProfile:
    """A flat printed leg in its own plane (local XY, thickness along Z), starting at the origin.

    The leg runs along +X: an upper beam ``width_mm`` wide, then a foot segment
    ``foot_mm`` long that bends ``offset_mm`` towards −Y and ends in a ball foot
    of diameter ``foot_width_mm``. The tip is the ball's far point, ``length_mm``
    along X and ``offset_mm`` along −Y from the origin.

    Attributes:
        length_mm: origin -> tip along X (mm).
        width_mm: width of the upper beam (mm).
        foot_mm: length of the foot segment along X (mm).
        foot_width_mm: width of the foot segment and diameter of the ball (mm).
        offset_mm: sideways offset of the tip towards −Y (mm).
        start_mm: where the upper beam starts along X (mm, may be negative to sink
            it into a mounting wall).
    """

    length_mm: float
    width_mm: float
    foot_mm: float
    foot_width_mm: float
    offset_mm: float = 0.0
    start_mm: float = 0.0

    def tip(self) -> tf.Matrix:
        """(4, 4) pose of the tip in the leg frame (axes of the leg frame)."""
        return tf.translation((self.length_mm, -self.offset_mm, 0.0))

    def shape(self) -> csg.Node:
        """The leg as CSG (boxes and a sphere), mm."""
        r = self.foot_width_mm / 2.0
        tip = np.array([self.length_mm, -self.offset_mm])
        knee_x = min(max(self.length_mm - self.foot_mm, self.start_mm + r),
                     self.length_mm - r - 1.0)
        knee = np.array([knee_x, 0.0])
        seg = tip - knee
        seg_len = tf.norm(seg)
        d = seg / seg_len
        centre = tip - r * d
        pieces: list[csg.Node] = [csg.Sphere(r).translate((centre[0], centre[1], 0.0))]
        beam = knee_x - self.start_mm
        if beam > 0:
            pieces.append(csg.Box((beam, self.width_mm, LEG_THICKNESS_MM)).translate(
                (self.start_mm + beam / 2.0, 0.0, 0.0)))
        # Foot segment: from the knee to the ball centre, with a round joint at the knee.
        foot_len = tf.norm(centre - knee)
        if foot_len > 0.5:
            mid = (knee + centre) / 2.0
            ang = math.degrees(math.atan2(d[1], d[0]))
            pieces.append(csg.Box((foot_len, self.foot_width_mm, LEG_THICKNESS_MM))
                          .transform(tf.mul(tf.translation((mid[0], mid[1], 0.0)), rz(ang))))
        pieces.append(csg.Cylinder(min(self.width_mm, self.foot_width_mm) / 2.0,
                                   LEG_THICKNESS_MM).translate((knee[0], 0.0, 0.0)))
        return csg.union(*pieces)


def polar(radius_mm: float, azimuth_deg: float) -> tf.Matrix:
    """Rz(azimuth) · T(radius, 0, 0): a frame on a circle, X pointing radially out."""
    return tf.mul(rz(azimuth_deg), tf.translation((radius_mm, 0.0, 0.0)))


def leg_azimuths(legs: int) -> list[float]:
    """Azimuths (degrees) of ``legs`` legs evenly around +Z, leg 1 at 45°."""
    return [45.0 + k * 360.0 / legs for k in range(legs)]


def ring_radius(legs: int, half_width_mm: float, margin_mm: float = 1.0) -> float:
    """Smallest radius at which ``legs`` radial strips of ``half_width_mm`` do not overlap (mm)."""
    return half_width_mm / math.tan(math.pi / legs) + margin_mm


def star_plate(disc_radius_mm: float, azimuths_deg: Sequence[float], arm_length_mm: float,
               arm_width_mm: float, thickness_mm: float, z_mm: float) -> csg.Node:
    """A flat star: a centre disc and one radial arm per azimuth, centred at height ``z_mm``.

    Each arm runs from the centre to ``arm_length_mm`` along its azimuth, ``arm_width_mm``
    wide; the plate is ``thickness_mm`` thick (mm).
    """
    t = thickness_mm
    disc = csg.Cylinder(disc_radius_mm, t)
    arms = [csg.Box((arm_length_mm, arm_width_mm, t)).translate((arm_length_mm / 2.0, 0.0, 0.0))
            .transform(rz(a)) for a in azimuths_deg]
    return csg.union(disc, *arms).translate((0.0, 0.0, z_mm))


def servo_points(poses: Sequence[tf.Matrix], points_mm: Sequence[Sequence[float]]
                 ) -> list[tuple[float, float, float]]:
    """``points_mm`` given in the servo frame, mapped through every pose in ``poses`` (mm)."""
    out = []
    for m in poses:
        for p in points_mm:
            q = tf.mul(m, np.array([p[0], p[1], p[2], 1.0]))
            out.append((float(q[0]), float(q[1]), float(q[2])))
    return out


def u_clamp(length_mm: float, radius_mm: float, thickness_mm: float) -> csg.Node:
    """:func:`components.arm_u.u_fork` with each cheek welded into the base.

    ``u_fork``'s cheek boxes only touch the base plate face to face, and the
    rounding of ``lx/2 + lx/2`` can leave a 1e-14 mm gap that splits the part
    into three shells; a short box overlapping each junction keeps it one solid.
    """
    t, r, lx = thickness_mm, radius_mm, length_mm
    zc = HORN_FACE_MM + t / 2.0
    welds = [csg.Box((1.0 + t / 2.0, 2 * r, t)).translate((lx - 0.5 + t / 4.0, 0.0, s * zc))
             for s in (1.0, -1.0)]
    return csg.union(u_fork(lx, r, t), *welds)


def star_body(component: str, params: Mapping[str, float], poses: Sequence[tf.Matrix],
              holes: Sequence[Sequence[float]], disc_radius_mm: float,
              azimuths_deg: Sequence[float], arm_length_mm: float,
              arm_width_mm: float) -> Build:
    """A body of two star plates (top and bottom) around servos placed at ``poses``.

    The plates sit on both faces of the servo layer, each pierced by the screw holes
    ``holes`` (their x, y); servo k carries the male anchor ``leg<k>``.
    """
    t = params["Thickness"]
    parts = []
    for name, side in (("top", 1.0), ("bottom", -1.0)):
        z = side * (xl320.HALF_WIDTH_MM + t / 2.0)
        plate = star_plate(disc_radius_mm, azimuths_deg, arm_length_mm, arm_width_mm, t, z)
        parts.append(Part(name, plate - screw_holes([(x, y, z) for x, y, _ in holes],
                                                     (0, 0, 1), t + 2.0)))
    models: list[Model] = []
    for k, m in enumerate(poses, start=1):
        models.extend(xl320.servo_models(m, prefix=f"servo{k}", anchor=f"leg{k}"))
    return Build(component, dict(params), parts=tuple(parts), models=tuple(models))
