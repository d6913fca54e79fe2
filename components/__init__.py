"""The parametric component library (XL-320 family) and, later, the robot corpus.

:data:`REGISTRY` is a plain name -> :class:`~legbots_core.component.Component`
map; every entry passes one contract test (tests/components/test_contract.py).
"""

from __future__ import annotations

from components import arm_u, xl320
from legbots_core.component import Component

REGISTRY: dict[str, Component] = {c.name: c for c in (xl320.COMPONENT, arm_u.COMPONENT)}
