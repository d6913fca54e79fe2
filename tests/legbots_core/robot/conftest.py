"""Fixtures: the toy robot of :mod:`tests.legbots_core.robot.toy`, parsed and compiled once."""

from __future__ import annotations

import tomllib

import pytest

from legbots_core.robot import CompiledRobot, RobotSpec, compile_robot, parse_robot
from legbots_core.solid import CompileSettings
from tests.legbots_core.robot.toy import REGISTRY, TOY_ROBOT


@pytest.fixture(scope="session")
def toy_spec() -> RobotSpec:
    return parse_robot(tomllib.loads(TOY_ROBOT), "toy.toml")


@pytest.fixture(scope="session")
def toy_robot(toy_spec: RobotSpec) -> CompiledRobot:
    return compile_robot(toy_spec, REGISTRY, settings=CompileSettings(voxel_pitch_mm=1.0))
