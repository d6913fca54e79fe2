"""The toy robot (tests/legbots_core/robot/toy.py), compiled once for the simulation tests."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from legbots_core.gait import gait_from_values
from legbots_core.robot import CompiledRobot, compile_robot, parse_robot
from legbots_core.sim.episode import Controller
from tests.legbots_core.robot.toy import REGISTRY, TOY_ROBOT

TOY_GAIT = {"z": 40.0, "dx": 40.0, "freq": 1.5}


@pytest.fixture(scope="session")
def robot() -> CompiledRobot:
    return compile_robot(parse_robot(tomllib.loads(TOY_ROBOT), "toy.toml"), REGISTRY)


@pytest.fixture(scope="session")
def posture(robot: CompiledRobot) -> np.ndarray:
    """Joint angles of the toy gait's posture at t = 0."""
    return Controller(robot, gait_from_values(len(robot.legs), TOY_GAIT)).targets(0.0)
