"""u_bar: a U clamp with a round bar ending in a ball foot (female, tip).

A U fork clamps the horns at the origin (female anchor ``a``, joint axis
+Z; the clamped servo lies along +Y at the zero pose), its base's inner face
``UHeight`` mm out along +X. A bar of radius ``BarRadius`` leaves the base
along +X and ends in a ball of radius ``BarRadius`` + 3 mm; the tip is the
ball's far point, ``BarLength`` mm beyond the base's outer face.
"""

from __future__ import annotations

from collections.abc import Mapping

from components._shapes import u_clamp
from components.xl320 import CONNECTOR
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg

RADIUS_MM = 8.0
THICKNESS_MM = 2.2
BALL_EXTRA_MM = 3.0


def _build(p: Mapping[str, float]) -> Build:
    uh, length, rb, t = p["UHeight"], p["BarLength"], p["BarRadius"], THICKNESS_MM
    x0 = uh + t / 2.0  # the bar starts inside the base plate
    x_tip = uh + t + length
    ball_r = rb + BALL_EXTRA_MM
    bar_len = x_tip - ball_r - x0
    bar = csg.Cylinder(rb, bar_len).rotate((0.0, 90.0, 0.0)).translate((x0 + bar_len / 2, 0, 0))
    shape = csg.union(
        u_clamp(uh, RADIUS_MM, t),
        bar,
        csg.Sphere(ball_r).translate((x_tip - ball_r, 0.0, 0.0)),
        csg.Anchor("a", "female", CONNECTOR),
        csg.Tip("tip").translate((x_tip, 0.0, 0.0)),
    )
    return Build("u_bar", dict(p), parts=(Part("u_bar", shape),))


COMPONENT = Component(
    name="u_bar",
    params=(
        Param("BarLength", 60, 20, 200, "mm", "outer face of the U base -> tip"),
        Param("BarRadius", 3, 2, 10, "mm", "bar radius (the ball is 3 mm larger)"),
        Param("UHeight", 25, 15, 100, "mm", "clamped axis -> inner face of the U base"),
    ),
    build_fn=_build,
    doc="U clamp with a round bar ending in a ball foot",
)
