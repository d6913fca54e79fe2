"""arm_u: a printed U bracket with horn fixations at both ends (2 × female).

The U clamps a servo by its horn and counter-horn (female anchor ``a`` at the
origin, joint axis +Z, as the servo frame of :mod:`components.xl320`). Its two
cheeks run ``Height`` mm along +X to a base plate; on the outside of the base
a second horn fixation receives another servo's horn (female anchor ``b``,
joint axis along X, turned by ``Angle`` about X). Horn bores and screw holes
are visual-only details.
"""

from __future__ import annotations

from collections.abc import Mapping

from components.xl320 import CONNECTOR, HORN_FACE_MM, horn_cheek
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf


def u_fork(length_mm: float, radius_mm: float, thickness_mm: float) -> csg.Node:
    """Two cheeks clamping a servo's horns (axis Z at the origin) joined by a base at +X.

    The base's inner face is at x = ``length_mm``; its outer face at
    x = ``length_mm`` + ``thickness_mm``.
    """
    t, r, lx = thickness_mm, radius_mm, length_mm
    zc = HORN_FACE_MM + t / 2.0
    cheeks = []
    for side in (1.0, -1.0):
        reach = lx + t / 2.0  # sink the cheek into the base: one solid at every height
        cheek = horn_cheek(r, t) + csg.Box((reach, 2 * r, t)).translate((reach / 2.0, 0.0, 0.0))
        cheeks.append(cheek.translate((0.0, 0.0, side * zc)))
    base = csg.Box((t, 2 * r, 2 * (HORN_FACE_MM + t))).translate((lx + t / 2.0, 0.0, 0.0))
    return csg.union(*cheeks, base)


def _build(p: Mapping[str, float]) -> Build:
    h, r, t, angle = p["Height"], p["Radius"], p["Thickness"], p["Angle"]
    fork = u_fork(h, r, t)
    # Outer horn fixation on the base: a cheek whose axis is +X, turned by Angle.
    to_b_face = tf.mul(tf.translation((h + t, 0.0, 0.0)), tf.rotation_axis_angle((1, 0, 0), angle))
    outer = horn_cheek(r, t).rotate((0.0, 90.0, 0.0)).translate((t / 2.0, 0.0, 0.0))
    # Anchor b: where the child servo's frame origin lands, its horn side (+Z) facing the base.
    b_pose = tf.mul(tf.mul(to_b_face, tf.translation((HORN_FACE_MM + t, 0.0, 0.0))),
                    tf.rotation_xyz((0, -90, 0)))
    shape = csg.union(
        fork,
        outer.transform(to_b_face),
        csg.Anchor("a", "female", CONNECTOR),
        csg.Anchor("b", "female", CONNECTOR).transform(b_pose),
    )
    return Build("arm_u", dict(p), parts=(Part("u", shape),))


COMPONENT = Component(
    name="arm_u",
    params=(
        Param("Height", 25, 15, 200, "mm", "distance from the clamped axis to the base plate"),
        Param("Radius", 8, 6, 15, "mm", "half-width of the cheeks and radius of the horn discs"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "wall thickness", quantum=0.1),
        Param("Angle", 0, -90, 90, "deg", "turn of the outer fixation about the bracket axis"),
    ),
    build_fn=_build,
    doc="U bracket clamping a servo's horns, with a second horn fixation on its base",
)
