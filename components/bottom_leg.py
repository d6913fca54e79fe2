"""bottom_leg: servo with a leg fixed to its far end (the bottom) (male, tip).

Male anchor ``a`` is the servo's shaft at the origin (servo frame of
:mod:`components.xl320`); the tip is the leg's foot. Geometry and parameter
meanings: :func:`components._legs.build_motor_leg` (mount ``"bottom"``).
"""

from __future__ import annotations

from collections.abc import Mapping

from components._legs import build_motor_leg, motor_leg_params
from legbots_core.component import Build, Component


def _build(p: Mapping[str, float]) -> Build:
    return build_motor_leg("bottom_leg", "bottom", p)


COMPONENT = Component(
    name="bottom_leg",
    params=motor_leg_params(20, 10, 20, 10, 3, 45),
    build_fn=_build,
    doc="servo with a leg fixed to its far end (the bottom)",
)
