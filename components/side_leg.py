"""side_leg: servo with a leg screwed along its side face (male, tip).

Male anchor ``a`` is the servo's shaft at the origin (servo frame of
:mod:`components.xl320`); the tip is the leg's foot. Geometry and parameter
meanings: :func:`components._legs.build_motor_leg` (mount ``"side"``).
"""

from __future__ import annotations

from collections.abc import Mapping

from components._legs import build_motor_leg, motor_leg_params
from legbots_core.component import Build, Component


def _build(p: Mapping[str, float]) -> Build:
    return build_motor_leg("side_leg", "side", p)


COMPONENT = Component(
    name="side_leg",
    params=motor_leg_params(60, 20, 20, 10, 15, 45, size_a_min=30),
    build_fn=_build,
    doc="servo with a leg screwed along its side face",
)
