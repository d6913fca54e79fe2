"""The parametric component library (XL-320 family) and, later, the robot corpus.

:data:`REGISTRY` is a plain name -> :class:`~legbots_core.component.Component`
map; every entry passes one contract test (tests/components/test_library.py).
"""

from __future__ import annotations

from components import (
    arm_leg,
    arm_to_arm,
    arm_to_side,
    arm_u,
    block,
    body,
    body_arms,
    body_side,
    bottom_leg,
    bottom_leg_angle,
    double_u,
    side_leg,
    side_to_side,
    square_body,
    square_body_side,
    u_bar,
    u_leg,
    u_leg_angle,
    xl320,
)
from legbots_core.component import Component

REGISTRY: dict[str, Component] = {c.name: c for c in (
    xl320.COMPONENT,
    arm_u.COMPONENT,
    body.COMPONENT,
    body_arms.COMPONENT,
    body_side.COMPONENT,
    square_body.COMPONENT,
    square_body_side.COMPONENT,
    double_u.COMPONENT,
    arm_to_arm.COMPONENT,
    arm_to_side.COMPONENT,
    side_to_side.COMPONENT,
    block.COMPONENT,
    arm_leg.COMPONENT,
    bottom_leg.COMPONENT,
    bottom_leg_angle.COMPONENT,
    side_leg.COMPONENT,
    u_leg.COMPONENT,
    u_leg_angle.COMPONENT,
    u_bar.COMPONENT,
)}
