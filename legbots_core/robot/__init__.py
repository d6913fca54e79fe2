"""Robots: robot files, assembly into compiled robots, kinematics and URDF export.

The core receives the component registry as an argument; ``components.corpus``
binds it to the library and ships the corpus r01..r22.
"""

from legbots_core.robot.assembly import (
    CompileFn,
    assembled_csg,
    compile_robot,
    find_legs,
    plain_compile,
)
from legbots_core.robot.check import check_robot, load_robot
from legbots_core.robot.model import CompiledRobot, Joint, Leg, Link, Tip, Visual
from legbots_core.robot.record import compile_cached, from_record, robot_inputs, to_record
from legbots_core.robot.spec import NodeSpec, RobotFileError, RobotSpec, parse_robot

__all__ = [
    "CompileFn", "CompiledRobot", "Joint", "Leg", "Link", "NodeSpec", "RobotFileError",
    "RobotSpec", "Tip", "Visual", "assembled_csg", "check_robot", "compile_cached",
    "compile_robot", "find_legs", "from_record", "load_robot", "parse_robot", "plain_compile",
    "robot_inputs", "to_record",
]
