"""square_body: a rectangular body, two rows of servos with vertical shafts (Legs × male).

See :mod:`components._square` for the layout. Male anchor ``legk`` is servo
k's shaft (Z axis +Z; left row Y axis +Y, right row Y axis −Y; with Outward = 1,
X forward for the front legs and backward for the rear ones); the plates
are cut around each shaft so the horns and the child's clamp turn freely.
"""

from __future__ import annotations

from collections.abc import Mapping

from components._square import build_square, square_params
from legbots_core.component import Build, Component


def _build(p: Mapping[str, float]) -> Build:
    return build_square("square_body", p, side=False)


COMPONENT = Component(
    name="square_body",
    params=square_params(40, 80, thickness=True),
    build_fn=_build,
    doc="rectangular body, two rows of servos with vertical shafts",
)
