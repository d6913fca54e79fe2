"""double_u: two U brackets back to back, their clamped axes ``Height`` apart (2 × female).

The first U clamps a servo's horns at the origin (female anchor ``a``, joint
axis +Z, the servo frame of :mod:`components.xl320`); its cheeks run along +X
to a base plate centred at x = ``Height``/2 that both U's share. The second U
runs on to x = ``Height`` and is turned by ``Angle`` about the X axis (90°:
the two joint axes are perpendicular, the classic hip). Female anchor ``b``
is at (``Height``, 0, 0) with its Z axis Rx(``Angle``)·Z. Each clamped servo
lies along its anchor's +Y at the zero pose, clear of the base.
"""

from __future__ import annotations

from collections.abc import Mapping

from components._shapes import rz, u_clamp
from components.xl320 import CONNECTOR
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf


def _build(p: Mapping[str, float]) -> Build:
    h, r, t, angle = p["Height"], p["Radius"], p["Thickness"], p["Angle"]
    arm = h / 2.0 - t / 2.0  # both base plates coincide at x = h/2
    b_pose = tf.mul(tf.translation((h, 0.0, 0.0)), tf.rotation_axis_angle((1, 0, 0), angle))
    shape = csg.union(
        u_clamp(arm, r, t),
        u_clamp(arm, r, t).transform(tf.mul(b_pose, rz(180.0))),
        csg.Anchor("a", "female", CONNECTOR),
        csg.Anchor("b", "female", CONNECTOR).transform(b_pose),
    )
    return Build("double_u", dict(p), parts=(Part("u", shape),))


COMPONENT = Component(
    name="double_u",
    params=(
        Param("Height", 45, 30, 200, "mm", "distance between the two clamped axes"),
        Param("Radius", 8, 8, 15, "mm", "half-width of the cheeks and radius of the horn discs"),
        Param("Thickness", 2.2, 2.2, 5, "mm", "wall thickness", quantum=0.1),
        Param("Angle", 90, -90, 90, "deg", "turn of the second U about the bracket axis"),
    ),
    build_fn=_build,
    doc="two U brackets back to back, clamped axes Height apart, the second turned by Angle",
)
