"""Walking evidence: r01 with a hand-picked (not optimized) gait walks forward along +X."""

from __future__ import annotations

import pytest

from components import corpus
from legbots_core.scores import Status
from legbots_core.sim.episode import SimSettings, simulate, task
from legbots_core.sim.world import PhysicsSettings

HAND_PICKED = {"z": 60.0, "dx": 50.0, "freq": 1.5, "lH": 25.0}
"""A trot: body 60 mm high, 50 mm strides at 1.5 Hz, feet lifted 25 mm."""


@pytest.mark.slow
@pytest.mark.parametrize("backlash", [True, False])
def test_r01_walks_forward_with_a_hand_picked_gait(backlash: bool) -> None:
    robot = corpus.compile("r01")
    res = simulate(robot, HAND_PICKED, task("walk"),
                   SimSettings(physics=PhysicsSettings(backlash=backlash)))
    assert res.status is Status.OK
    assert res.terms["x_mm"] > 200.0, res.terms  # measured: several hundred mm in 6 s
    assert abs(res.terms["y_mm"]) < res.terms["x_mm"], "mostly forward"
    assert res.terms["impulse_ns"] < 1.0, "walking, not crawling"
