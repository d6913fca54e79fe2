"""square_body_side: a rectangular body, two rows of servos lying on their side (Legs × male).

See :mod:`components._square` for the layout. Every servo's shaft is
horizontal along the body's length: male anchor ``legk`` has its Z axis +X in
the left row and −X in the right row, its Y axis pointing outwards (±Y) and
its X axis −Z. Plates are 2.2 mm thick.
"""

from __future__ import annotations

from collections.abc import Mapping

from components._square import build_square, square_params
from legbots_core.component import Build, Component


def _build(p: Mapping[str, float]) -> Build:
    return build_square("square_body_side", p, side=True)


COMPONENT = Component(
    name="square_body_side",
    params=square_params(40, 90, thickness=False),
    build_fn=_build,
    doc="rectangular body, two rows of servos lying on their side",
)
