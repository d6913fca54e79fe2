"""The experiment against its robot, without Ray or the optimizer (``legbots validate``
and ``legbots submit`` share it)."""

from __future__ import annotations

from components import corpus
from legbots_core.errors import LegbotsError
from legbots_core.experiment.binding import SearchSpace, bind
from legbots_core.experiment.campaign import Run
from legbots_core.experiment.reader import ExperimentError, InvalidValueError
from legbots_core.robot import RobotSpec


def check_run(run: Run, robots: dict[str, tuple[RobotSpec, int]]) -> tuple[SearchSpace, int]:
    """Load the run's robot (cached in ``robots``) and bind the experiment to it.

    Returns:
        (search space, number of legs).

    Raises:
        ExperimentError: the robot cannot be loaded or the experiment does not fit it.
    """
    exp = run.experiment
    if exp.robot.ref not in robots:
        try:
            spec = corpus.load(exp.robot.ref)
            robots[exp.robot.ref] = (spec, corpus.counts(spec)[0])
        except LegbotsError as e:
            raise run.context.error(InvalidValueError, run.robot_key, str(e)) from None
    spec, legs = robots[exp.robot.ref]
    try:
        return bind(exp, spec, legs, run.context), legs
    except ExperimentError as e:
        if not run.robot_key.startswith("campaign."):
            raise
        raise type(e)(e.source, e.key, f"{e.reason} (in run {exp.name})", e.line) from None
