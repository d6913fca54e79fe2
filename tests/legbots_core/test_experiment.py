"""Experiment files: parsing, strict errors, binding to a robot, campaigns, digests."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from legbots_core.experiment.binding import bind, strategy_settings
from legbots_core.experiment.campaign import load_runs, merge, parse_runs
from legbots_core.experiment.model import (
    canonical_json,
    digest,
    identity,
    run_id,
    simulation_dict,
    to_dict,
)
from legbots_core.experiment.parse import (
    load_experiment,
    parse_experiment,
    parse_mapping,
    parse_simulation,
)
from legbots_core.experiment.reader import (
    ExperimentError,
    ExperimentSyntaxError,
    InvalidValueError,
    MissingKeyError,
    OutOfRangeError,
    UnknownKeyError,
    WrongTypeError,
)
from legbots_core.ranges import Range, RangeError, ranges
from legbots_core.robot import RobotSpec, parse_robot
from legbots_core.servo import ServoParams
from legbots_core.sim.episode import TASKS, SimSettings
from legbots_core.sim.world import PhysicsSettings
from tests.legbots_core.robot.toy import TOY_ROBOT

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "experiments").glob("*.toml"))

MINIMAL = """\
[experiment]
name = "tiny"

[robot]
id = "toy"

[task]
name = "walk"

[budget]
max_evaluations = 100
"""

FULL = """\
# a comment
[experiment]
name = "full"
seed = 7
description = "every section"

[robot]
id = "toy"
search = { L1 = [30, 60], L2 = "full" }

[robot.fixed]
BODY = 40

[task]
name = "walk-energy"
duration_s = 4.0

[gait]
search = ["x", "z", "dx", "p3"]

[gait.fixed]
freq = 0.5

[simulation]
backlash = false
friction = 0.8
ik = "stochastic"

[simulation.servo]
tau_max_nm = 0.4

[optimizer]
restarts = 2
bipop = false
popsize = 8
sigma0 = 0.2
x0 = "random"

[budget]
max_evaluations = 500
max_wall_s = 60

[workers]
count = 2

[store]
root = "/tmp/legbots-store"

[streaming]
enabled = false
endpoint = "tcp/127.0.0.1:7450"
rate_hz = 15
max_wall_hz = 0
"""


@pytest.fixture(scope="module")
def toy() -> RobotSpec:
    return parse_robot(tomllib.loads(TOY_ROBOT), "toy.toml")


def with_lines(text: str, section: str, *lines: str) -> str:
    """``text`` with ``lines`` added at the end of ``[section]`` (the section added if absent)."""
    out, inserted, current = [], False, None
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            if current == section and not inserted:
                out.extend(lines)
                inserted = True
            current = stripped.strip("[]")
        out.append(line)
    if not inserted:
        out.extend(lines if current == section else [f"[{section}]", *lines])
    return "\n".join(out) + "\n"


def without_section(text: str, section: str) -> str:
    out, skip = [], False
    for line in text.splitlines():
        if line.strip().startswith("["):
            skip = line.strip().strip("[]") == section
        if not skip:
            out.append(line)
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_every_example_file_parses_and_round_trips(path: Path) -> None:
    runs = load_runs(path)
    assert runs
    for run in runs:
        assert parse_mapping(to_dict(run.experiment)) == run.experiment


def test_the_examples_promised_by_the_issue_exist() -> None:
    names = {p.stem for p in EXAMPLES}
    assert {"quickstart", "walk", "walk_energy", "checkpoints", "low_frequency",
            "corpus_campaign"} <= names
    readme = (ROOT / "experiments" / "README.md").read_text()
    assert all(f"`{p.name}`" in readme for p in EXAMPLES)


def test_minimal_file_takes_the_paper_defaults() -> None:
    e = parse_experiment(MINIMAL, "tiny.toml")
    assert (e.seed, e.task.duration_s, e.task.score) == (1, 6.0, "distance")
    o = e.optimizer
    assert (o.restarts, o.bipop, o.popsize, o.sigma0, o.tolfun, o.tolx, o.elitism, o.x0) == (
        3, True, None, None, 1e-6, 1e-3, "initial", "defaults")
    assert e.simulation.physics.backlash and e.simulation.physics.friction == 0.5
    assert e.workers == "auto" and e.store_root is None
    assert e.streaming.endpoint == "tcp/127.0.0.1:7447"
    assert e.robot.search is None and e.gait.search is None


def test_full_file_maps_every_section() -> None:
    e = parse_experiment(FULL, "full.toml")
    assert e.robot.search == (("L1", (30.0, 60.0)), ("L2", None))
    assert e.robot.fixed == (("BODY", 40.0),)
    assert (e.task.name, e.task.score, e.task.duration_s) == ("walk-energy", "distance-energy",
                                                              4.0)
    assert e.task.task() == TASKS["walk-energy"].__class__("walk", "distance-energy", 4.0)
    assert e.gait.search == (("dx", None), ("p3", None), ("x", None), ("z", None))
    assert e.gait.fixed == (("freq", 0.5),)
    s = e.simulation
    assert (s.physics.backlash, s.physics.friction, s.ik, s.servo.tau_max_nm) == (
        False, 0.8, "stochastic", 0.4)
    assert s.servo.dt_s == s.physics.dt_s
    assert (e.optimizer.popsize, e.optimizer.sigma0, e.optimizer.x0) == (8, 0.2, "random")
    assert (e.budget.max_evaluations, e.budget.max_wall_s) == (500, 60.0)
    assert (e.workers, e.store_root, e.streaming.enabled) == (2, "/tmp/legbots-store", False)
    assert (e.streaming.rate_hz, e.streaming.max_wall_hz) == (15.0, 0.0)


BAD = [  # (edit of MINIMAL, error class, key path named, text of the message)
    (("optimizer", "tolfn = 1e-6"), UnknownKeyError, "optimizer.tolfn", "did you mean 'tolfun'"),
    (("optimiser", "restarts = 3"), UnknownKeyError, "optimiser", "did you mean 'optimizer'"),
    (("experiment", 'seed = "one"'), WrongTypeError, "experiment.seed", "expected an integer"),
    (("experiment", "seed = 0"), OutOfRangeError, "experiment.seed", "[1, "),
    (("optimizer", "tolfun = -1.0"), OutOfRangeError, "optimizer.tolfun", "out of range"),
    (("optimizer", "popsize = 4.5"), WrongTypeError, "optimizer.popsize", "an integer"),
    (("optimizer", 'elitism = "full"'), InvalidValueError, "optimizer.elitism", "'initial'"),
    (("optimizer", 'name = "optuna"'), InvalidValueError, "optimizer.name",
     "'bipop', 'tpe', 'optuna-cmaes', 'nsga2', 'random'"),
    (("optimizer", "name = 3"), WrongTypeError, "optimizer.name", "a string"),
    (("task", 'objectives = ["distance", "energi"]'), InvalidValueError, "task.objectives[1]",
     "did you mean 'energy'"),
    (("task", 'objectives = ["distance", "time"]'), InvalidValueError, "task.objectives[1]",
     "not an objective of the walk tasks"),
    (("task", 'objectives = ["distance", "distance"]'), InvalidValueError, "task.objectives[1]",
     "named twice"),
    (("task", 'objectives = ["energy"]'), InvalidValueError, "task.objectives", "two or more"),
    (("task", 'objectives = "energy"'), WrongTypeError, "task.objectives", "an array"),
    (("simulation", "friction = nan"), OutOfRangeError, "simulation.friction", "[0, 10]"),
    (("simulation", "backlash = 1"), WrongTypeError, "simulation.backlash", "a boolean"),
    (("simulation", "control_hz = 300"), InvalidValueError, "simulation.control_hz",
     "whole number"),
    (("simulation.servo", "tau_max_nm = 0"), OutOfRangeError, "simulation.servo.tau_max_nm",
     "(0, 100]"),
    (("gait.fixed", "frq = 0.5"), UnknownKeyError, "gait.fixed.frq", "did you mean 'freq'"),
    (("gait.fixed", "maxTurn = 0.5"), UnknownKeyError, "gait.fixed.maxTurn",
     "only used by the checkpoints"),
    (("gait.fixed", "freq = 5"), OutOfRangeError, "gait.fixed.freq", "[0, 4]"),
    (("gait", 'search = ["x", "zz"]'), UnknownKeyError, "gait.search[1]", "did you mean 'z'"),
    (("gait", "search = { z = [10, 400] }"), OutOfRangeError, "gait.search.z", "[0, 300] mm"),
    (("gait", "search = 3"), WrongTypeError, "gait.search", "an array of parameter names"),
    (("task", 'score = "checkpoints"'), InvalidValueError, "task.score", "'distance'"),
    (("task", "duration_s = -6"), OutOfRangeError, "task.duration_s", "(0, 600]"),
    (("robot", 'path = "x.toml"'), InvalidValueError, "robot", "exactly one"),
    (("workers", "count = 0"), OutOfRangeError, "workers.count", "[1, 4096]"),
    (("workers", 'count = "four"'), InvalidValueError, "workers.count", '"auto"'),
    (("streaming", 'endpoint = "127.0.0.1:7447"'), InvalidValueError, "streaming.endpoint",
     "PROTO/HOST:PORT"),
    (("streaming", 'endpoint = "tcp/127.0.0.1:99999"'), OutOfRangeError, "streaming.endpoint",
     "[1, 65535]"),
    (("streaming", "rate_hz = -1"), OutOfRangeError, "streaming.rate_hz", "[0, 1000]"),
    (("streaming", 'max_wall_hz = "fast"'), WrongTypeError, "streaming.max_wall_hz", "a number"),
    (("simulation", "max_start_overlap_mm = -1"), OutOfRangeError,
     "simulation.max_start_overlap_mm", "[0, 1000]"),
    (("simulation", "max_start_overlap_mm = true"), InvalidValueError,
     "simulation.max_start_overlap_mm", "false to turn the check off"),
]


@pytest.mark.parametrize(("line", "value"), [(None, 5.0), ("max_start_overlap_mm = 2", 2.0),
                                             ("max_start_overlap_mm = false", None)])
def test_the_start_overlap_limit_is_a_depth_or_off_and_round_trips(line, value) -> None:
    source = MINIMAL if line is None else with_lines(MINIMAL, "simulation", line)
    e = parse_experiment(source, "tiny.toml")
    assert e.simulation.max_start_overlap_mm == value
    assert parse_mapping(to_dict(e)) == e
    assert canonical_json(to_dict(e))  # JSON-native: false, not null or Infinity


@pytest.mark.parametrize(("edit", "cls", "key", "text"), BAD, ids=[b[2] for b in BAD])
def test_each_error_names_the_key_and_its_line(edit, cls, key, text) -> None:
    source = with_lines(MINIMAL, *edit)
    with pytest.raises(cls) as info:
        parse_experiment(source, "bad.toml")
    e = info.value
    assert e.key == key and f"bad.toml:{e.line}: {key}: " in str(e)
    assert text in str(e)
    line = source.splitlines()[e.line - 1]
    assert edit[1].split("=")[0].strip() in line or edit[0] in line


@pytest.mark.parametrize("section", ["experiment", "robot", "task", "budget"])
def test_a_missing_required_section_is_named(section: str) -> None:
    with pytest.raises(MissingKeyError, match=rf"missing section \[{section}\]") as info:
        parse_experiment(without_section(MINIMAL, section), "bad.toml")
    assert info.value.key == section


def test_an_empty_budget_is_refused() -> None:
    text = MINIMAL.replace("max_evaluations = 100", "")
    with pytest.raises(MissingKeyError, match="empty budget") as info:
        parse_experiment(text, "bad.toml")
    assert info.value.key == "budget" and info.value.line == text.splitlines().index(
        "[budget]") + 1


@pytest.mark.parametrize("name", ["bipop", "tpe", "optuna-cmaes", "nsga2", "random"])
def test_the_optimizer_name_round_trips_and_the_default_keeps_the_run_id(name: str) -> None:
    e = parse_experiment(with_lines(MINIMAL, "optimizer", f'name = "{name}"'))
    assert e.optimizer.name == name and parse_mapping(to_dict(e)) == e
    same = run_id(e) == run_id(parse_experiment(MINIMAL))
    assert same == (name == "bipop")  # written out or not, the default is one run
    assert "name" not in identity(parse_experiment(MINIMAL))["optimizer"]


def test_objectives_round_trip_and_their_absence_keeps_the_run_id() -> None:
    text = with_lines(MINIMAL, "task", 'objectives = ["distance", "energy"]')
    text = with_lines(text, "optimizer", 'name = "nsga2"')
    e = parse_experiment(text)
    assert e.task.objectives == ("distance", "energy") and parse_mapping(to_dict(e)) == e
    assert "objectives" not in identity(parse_experiment(MINIMAL))["task"]
    assert run_id(e) != run_id(parse_experiment(with_lines(MINIMAL, "optimizer",
                                                           'name = "nsga2"')))
    cp = parse_experiment(with_lines(with_lines(
        MINIMAL.replace('name = "walk"', 'name = "checkpoints"'), "task",
        'objectives = ["speed", "time"]'), "optimizer", 'name = "tpe"'), "cp.toml")
    assert cp.task.objectives == ("speed", "time")


@pytest.mark.parametrize("line", [None, 'name = "bipop"', 'name = "optuna-cmaes"'])
def test_a_single_objective_optimizer_refuses_several_objectives(line: str | None) -> None:
    text = with_lines(MINIMAL, "task", 'objectives = ["distance", "energy"]')
    text = text if line is None else with_lines(text, "optimizer", line)
    key = "optimizer.name" if line and "optuna" in line else "task.objectives"
    with pytest.raises(InvalidValueError, match=rf"bad.toml:\d+: {key}: .*'tpe', 'nsga2', "
                       r"'random'") as info:
        parse_experiment(text, "bad.toml")
    assert info.value.key == key


def test_an_optimizer_other_than_bipop_needs_an_evaluation_budget() -> None:
    text = MINIMAL.replace("max_evaluations = 100", "max_wall_s = 60")
    assert parse_experiment(text).budget.max_evaluations is None  # BIPOP: wall time alone
    with pytest.raises(MissingKeyError, match=r"budget.max_evaluations: optimizer 'tpe' needs"):
        parse_experiment(with_lines(text, "optimizer", 'name = "tpe"'), "bad.toml")


def test_strategy_settings_carry_the_optimizer_and_the_objective_count(toy: RobotSpec) -> None:
    text = with_lines(MINIMAL, "task", 'objectives = ["distance", "speed", "energy"]')
    e = parse_experiment(with_lines(text, "optimizer", 'name = "tpe"'))
    s = strategy_settings(e, bind(e, toy, 4))
    assert (s.name, s.objectives) == ("tpe", 3)
    d = parse_experiment(MINIMAL)
    assert (strategy_settings(d, bind(d, toy, 4)).name,
            strategy_settings(d, bind(d, toy, 4)).objectives) == ("bipop", 1)


def test_an_evaluation_time_limit_is_positive_round_trips_and_keeps_the_run_id() -> None:
    timed = MINIMAL.replace("max_evaluations = 100", "max_evaluations = 100\n"
                            "evaluation_timeout_s = 30")
    e = parse_experiment(timed)
    assert e.budget.evaluation_timeout_s == 30.0
    assert parse_mapping(to_dict(e)) == e
    assert run_id(e) == run_id(parse_experiment(MINIMAL))
    with pytest.raises(OutOfRangeError, match=r"budget.evaluation_timeout_s"):
        parse_experiment(timed.replace("= 30", "= 0"))
    with pytest.raises(ExperimentError, match="empty budget"):
        parse_experiment(timed.replace("max_evaluations = 100\n", ""))


def _outside(r: Range) -> list[float]:
    """Values just outside ``r`` on each bounded side."""
    out = []
    if r.low is not None:
        out.append(r.low if r.low_open else r.low - 1)
    if r.high is not None:
        out.append(r.high if r.high_open else r.high + 1)
    return out


@pytest.mark.parametrize(("cls", "section"), [(PhysicsSettings, "simulation"),
                                              (SimSettings, "simulation"),
                                              (ServoParams, "simulation.servo")])
def test_a_files_bounds_are_the_settings_own(cls: type, section: str) -> None:
    """Every bounded setting refuses the same values in a file and in code."""
    declared = {n: r for n, r in ranges(cls).items() if (cls, n) != (ServoParams, "dt_s")}
    assert declared
    for name, r in declared.items():
        for bad in _outside(r):
            interval = re.escape(r.text())
            with pytest.raises(OutOfRangeError, match=rf"{section}.{name}: .* {interval}"):
                parse_experiment(with_lines(MINIMAL, section, f"{name} = {bad!r}"))
            table = {"servo": {name: bad}} if cls is ServoParams else {name: bad}
            with pytest.raises(OutOfRangeError,  # a request's table: the same reader
                               match=rf"^request: {section}.{name}: .* {interval}"):
                parse_simulation(table, "request")
            with pytest.raises(RangeError, match=rf"{name} = .* {interval}"):
                cls(**{name: bad})


def _edge_settings() -> list[SimSettings]:
    """Settings with every bounded field at each closed end of its range in turn."""
    out = [SimSettings(), SimSettings(max_start_overlap_mm=None, ik="stochastic",
                                      start="posture")]
    for cls in (PhysicsSettings, ServoParams, SimSettings):
        for name, r in ranges(cls).items():
            if name == "dt_s":  # the one step of physics and servos (and the control rate)
                continue
            for end, is_open in ((r.low, r.low_open), (r.high, r.high_open)):
                if end is None or is_open:
                    continue
                value = type(getattr(cls(), name))(end)
                base = SimSettings()
                if cls is PhysicsSettings:
                    s = replace(base, physics=replace(base.physics, **{name: value}))
                elif cls is ServoParams:
                    s = replace(base, servo=replace(base.servo, **{name: value}))
                else:
                    s = replace(base, **{name: value})
                out.append(s)
    return out


def test_a_simulation_table_reads_back_as_the_settings_it_was_written_from() -> None:
    """``parse_simulation(simulation_dict(s)) == s``: the request's hop loses nothing."""
    settings = _edge_settings()
    assert len(settings) > 10
    for s in settings:
        table = json.loads(json.dumps(simulation_dict(s)))  # as a request or a ledger holds it
        assert parse_simulation(table) == s
    assert parse_simulation({}) == SimSettings()  # a missing key takes its default


@pytest.mark.parametrize(("table", "key", "reason"), [
    ({"frictoin": 0.5}, "simulation.frictoin", "unknown key (did you mean 'friction'?)"),
    ({"servo": {"gain_per_sec": 30.0}}, "simulation.servo.gain_per_sec",
     "unknown key (did you mean 'gain_per_s'?)"),
    ({"servo": {"dt_s": 0.002}}, "simulation.servo.dt_s", "unknown key"),  # the physics' step
    ({"friction": "high"}, "simulation.friction", "expected a number"),
    ({"solver_iterations": 0}, "simulation.solver_iterations", "[1, 10000]"),
])
def test_a_request_table_is_read_strictly(table: dict[str, object], key: str,
                                          reason: str) -> None:
    """No key is dropped silently on the way to a worker (the lax reader did)."""
    with pytest.raises(ExperimentError) as e:
        parse_simulation(table, "request")
    assert str(e.value).startswith(f"request: {key}: ") and reason in str(e.value)


def test_invalid_toml_gives_the_line() -> None:
    text = MINIMAL.replace('name = "walk"', 'name = walk')
    with pytest.raises(ExperimentSyntaxError, match="invalid TOML") as info:
        parse_experiment(text, "bad.toml")
    assert info.value.line == text.splitlines().index("name = walk") + 1
    assert str(info.value).startswith(f"bad.toml:{info.value.line}: ")


def test_every_error_is_a_legbots_error() -> None:
    from legbots_core.errors import LegbotsError

    for cls in (ExperimentSyntaxError, UnknownKeyError, MissingKeyError, WrongTypeError,
                InvalidValueError, OutOfRangeError):
        assert issubclass(cls, ExperimentError) and issubclass(cls, LegbotsError)


def test_a_parameter_both_searched_and_fixed_is_refused() -> None:
    text = with_lines(MINIMAL, "gait", 'search = ["freq", "z"]', "fixed = { freq = 1.0 }")
    with pytest.raises(InvalidValueError, match="both searched"):
        parse_experiment(text, "bad.toml")


def test_relative_robot_paths_are_taken_from_the_experiment_directory(tmp_path: Path) -> None:
    f = tmp_path / "sub" / "e.toml"
    f.parent.mkdir()
    f.write_text(MINIMAL.replace('id = "toy"', 'path = "../robots/toy.toml"'))
    e = load_experiment(f)
    assert (e.robot.kind, Path(e.robot.ref)) == ("path", tmp_path / "robots" / "toy.toml")


# ---- binding to the robot -------------------------------------------------------------


def test_default_search_is_every_robot_and_gait_parameter(toy: RobotSpec) -> None:
    space = bind(parse_experiment(MINIMAL), toy, 4)
    assert space.morphology.names == ("BODY", "L1", "L2")
    assert space.gait.names == ("x", "y", "z", "freq", "lX", "lH", "lS", "support", "dx",
                                "p2", "p3", "p4")
    assert space.dimension == 3 + (4 - 1) + 9
    np.testing.assert_allclose(space.defaults()[:3], [(30 - 20) / 40, (40 - 25) / 55,
                                                      (60 - 30) / 90])


def test_narrowed_ranges_and_fixed_values_shape_the_space(toy: RobotSpec) -> None:
    space = bind(parse_experiment(FULL), toy, 4)
    assert space.morphology.names == ("L1", "L2")
    assert (space.morphology["L1"].min, space.morphology["L1"].max) == (30.0, 60.0)
    assert dict(space.morphology_fixed) == {"BODY": 40.0}
    assert space.gait.names == ("x", "z", "dx", "p3")
    robot, gait = space.decode(np.ones(space.dimension))
    assert robot == {"BODY": 40.0, "L1": 60.0, "L2": 120.0}
    assert gait == {"freq": 0.5, "x": 3.0, "z": 300.0, "dx": 300.0, "p3": 1.0}


RATIO_ROBOT = TOY_ROBOT.replace(
    "[params]\n", '[params]\nR = { default = 0.5, min = 0, max = 1, unit = "ratio" }\n')
"""The toy robot with a dimensionless parameter in [0, 1] (a ratio: never rounded)."""


def test_a_ratio_parameter_is_decoded_continuously_and_lengths_in_whole_mm() -> None:
    spec = parse_robot(tomllib.loads(RATIO_ROBOT), "toy.toml")
    space = bind(parse_experiment(MINIMAL), spec, 4)
    assert space.morphology.names == ("R", "BODY", "L1", "L2")
    assert [s.step for s in space.morphology.specs] == [0.0, 1.0, 1.0, 1.0]
    for u in (0.37, 0.5004, 0.81):
        robot, _ = space.decode(np.full(space.dimension, u))
        assert robot["R"] == u  # not 0 or 1
        assert robot["L1"] == math.floor(25 + u * 55 + 0.5)  # whole mm, half away from zero
        assert spec.resolve(robot) == robot  # what the compiler builds is what was decoded


def test_a_fixed_ratio_keeps_its_value_and_a_fixed_length_is_rounded() -> None:
    spec = parse_robot(tomllib.loads(RATIO_ROBOT), "toy.toml")
    exp = parse_experiment(MINIMAL.replace('id = "toy"\n', 'id = "toy"\nfixed = { R = 0.25, '
                                           'BODY = 40.5 }\n'))
    space = bind(exp, spec, 4)
    assert dict(space.morphology_fixed) == {"R": 0.25, "BODY": 41.0}


def test_checkpoints_add_the_steering_parameters(toy: RobotSpec) -> None:
    e = parse_experiment(MINIMAL.replace('name = "walk"', 'name = "checkpoints"'))
    assert e.task.duration_s == 15.0
    assert bind(e, toy, 4).gait.names[-2:] == ("maxTurn", "kt")


ROBOT_BAD = [
    (("robot.fixed", "L11 = 40"), UnknownKeyError, "robot.fixed.L11", "did you mean 'L1'"),
    (("robot.fixed", "BODY = 10"), OutOfRangeError, "robot.fixed.BODY", "[20, 60] mm"),
    (("robot", "search = { L2 = [20, 100] }"), OutOfRangeError, "robot.search.L2", "[30, 120]"),
    (("robot", 'search = ["body"]'), UnknownKeyError, "robot.search.body",
     "did you mean 'BODY'"),
    (("gait", 'search = ["p5"]'), UnknownKeyError, "gait.search.p5", "4 legs"),
    (("optimizer", "popsize = 200"), OutOfRangeError, "budget.max_evaluations",
     "one generation (201"),
]


@pytest.mark.parametrize(("edit", "cls", "key", "text"), ROBOT_BAD, ids=[b[2] for b in ROBOT_BAD])
def test_robot_dependent_errors_name_the_key(toy: RobotSpec, edit, cls, key, text) -> None:
    runs = parse_runs(with_lines(MINIMAL, *edit), "bad.toml")
    with pytest.raises(cls) as info:
        bind(runs[0].experiment, toy, 4, runs[0].context)
    assert info.value.key == key and text in str(info.value)
    assert info.value.line is not None


def test_strategy_settings_follow_the_optimizer_section(toy: RobotSpec) -> None:
    e = parse_experiment(FULL)
    space = bind(e, toy, 4)
    s = strategy_settings(e, space)
    assert (s.dimension, s.seed, s.restarts, s.bipop, s.popsize, s.sigma0) == (
        space.dimension, 7, 2, False, 8, 0.2)
    assert (s.max_evaluations, s.elitism, s.x0) == (500, True, None)
    d = parse_experiment(MINIMAL)
    s = strategy_settings(d, bind(d, toy, 4))
    assert s.x0 is not None
    np.testing.assert_allclose(s.x0, bind(d, toy, 4).defaults())
    assert (s.tolfun, s.tolx, s.restarts, s.bipop, s.elitism) == (1e-6, 1e-3, 3, True, True)


def test_nothing_to_search_is_refused(toy: RobotSpec) -> None:
    text = with_lines(MINIMAL, "robot", "search = []")
    text = with_lines(text, "gait", "search = []")
    with pytest.raises(InvalidValueError, match="nothing to search"):
        bind(parse_experiment(text), toy, 4)


# ---- campaigns -------------------------------------------------------------------------

CAMPAIGN = """\
[campaign]
name = "c"
robots = ["r01", "robots/quad.toml"]
tasks = ["walk", "checkpoints"]

[[campaign.variant]]
name = "base"

[[campaign.variant]]
name = "slow"
gait.fixed.freq = 0.5
simulation.backlash = false

[experiment]
seed = 3

[simulation]
friction = 0.7

[budget]
max_evaluations = 300
"""


def test_campaign_expands_robots_tasks_and_variants_in_order() -> None:
    runs = parse_runs(CAMPAIGN, "c.toml", Path("/data"))
    names = [r.experiment.name for r in runs]
    assert names == [f"c-{r}-{t}-{v}" for r in ("r01", "quad") for t in ("walk", "checkpoints")
                     for v in ("base", "slow")]
    by = {r.experiment.name: r.experiment for r in runs}
    slow, base = by["c-quad-checkpoints-slow"], by["c-quad-checkpoints-base"]
    assert (slow.robot.kind, slow.robot.ref) == ("path", "/data/robots/quad.toml")
    assert slow.task.name == "checkpoints" and slow.task.duration_s == 15.0
    assert slow.gait.fixed == (("freq", 0.5),) and base.gait.fixed == ()
    assert not slow.simulation.physics.backlash and base.simulation.physics.backlash
    assert slow.simulation.physics.friction == base.simulation.physics.friction == 0.7
    assert {r.experiment.seed for r in runs} == {3}
    assert len({digest(r.experiment) for r in runs}) == len(runs)


def test_campaign_seeds_repeat_every_run() -> None:
    text = CAMPAIGN.replace('tasks = ["walk", "checkpoints"]', 'tasks = ["walk"]\nseeds = [1, 2]')
    runs = parse_runs(text, "c.toml")
    assert [r.experiment.name for r in runs][:4] == ["c-r01-walk-base-s1", "c-r01-walk-base-s2",
                                                     "c-r01-walk-slow-s1", "c-r01-walk-slow-s2"]
    assert [r.experiment.seed for r in runs][:2] == [1, 2]


def test_campaign_without_variants_has_one_run_per_robot_and_task() -> None:
    text = CAMPAIGN.split("[[campaign.variant]]")[0] + "[budget]\nmax_evaluations = 300\n"
    assert [r.experiment.name for r in parse_runs(text, "c.toml")] == [
        "c-r01-walk", "c-r01-checkpoints", "c-quad-walk", "c-quad-checkpoints"]


def test_an_error_inside_a_variant_names_the_run_and_the_variant_line() -> None:
    text = CAMPAIGN.replace("gait.fixed.freq = 0.5", "gait.fixed.freq = 9.0")
    with pytest.raises(OutOfRangeError, match=r"in run c-r01-walk-slow\)") as info:
        parse_runs(text, "c.toml")
    assert info.value.key == "gait.fixed.freq"
    assert text.splitlines()[info.value.line - 1] == "gait.fixed.freq = 9.0"


@pytest.mark.parametrize(("edit", "cls", "key"), [
    (('tasks = ["walk", "checkpoints"]', 'tasks = ["walk", "chekpoints"]'), InvalidValueError,
     "campaign.tasks[1]"),
    (('robots = ["r01", "robots/quad.toml"]', "robots = []"), InvalidValueError,
     "campaign.robots"),
    (('robots = ["r01", "robots/quad.toml"]', 'robots = ["r01", "x/r01.toml"]'),
     InvalidValueError, "campaign.robots"),
    (('name = "slow"', 'name = "base"'), InvalidValueError, "campaign.variant[1].name"),
    (("gait.fixed.freq = 0.5", 'task.name = "walk"'), InvalidValueError,
     "campaign.variant[1].task.name"),
    (("gait.fixed.freq = 0.5", "gaitt.fixed.freq = 0.5"), UnknownKeyError,
     "campaign.variant[1].gaitt"),
    (("seed = 3", 'seed = 3\nname = "x"'), InvalidValueError, "experiment.name"),
])
def test_campaign_errors_name_the_key(edit, cls, key) -> None:
    with pytest.raises(cls) as info:
        parse_runs(CAMPAIGN.replace(*edit), "c.toml")
    assert info.value.key == key


def test_merge_replaces_values_and_merges_tables() -> None:
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 1}
    assert merge(base, {"a": {"c": [3]}, "e": 2}) == {"a": {"b": 1, "c": [3]}, "d": 1, "e": 2}
    assert base == {"a": {"b": 1, "c": [1, 2]}, "d": 1}


# ---- canonical form and digest ---------------------------------------------------------


def test_canonical_json_is_sorted_and_parses_back() -> None:
    e = parse_experiment(FULL)
    text = canonical_json(to_dict(e))
    assert json.loads(text) == to_dict(e)
    keys = list(json.loads(text))
    assert keys == sorted(keys) and " " not in text.replace("every section", "")


def test_digest_ignores_key_order_comments_and_int_or_float_spelling() -> None:
    shuffled = "\n".join(reversed(FULL.split("\n\n"))) + "\n# trailing comment\n"
    shuffled = shuffled.replace("friction = 0.8", "friction = 0.8  # kept").replace(
        "max_wall_s = 60", "max_wall_s = 60.0")
    assert parse_experiment(shuffled) == parse_experiment(FULL)
    assert digest(parse_experiment(shuffled)) == digest(parse_experiment(FULL))


def test_the_order_of_searched_and_fixed_names_carries_no_meaning() -> None:
    a = with_lines(MINIMAL, "gait", 'search = ["z", "x"]', "fixed = { freq = 1.0, dx = 50 }")
    b = with_lines(MINIMAL, "gait", 'search = ["x", "z"]', "fixed = { dx = 50, freq = 1.0 }")
    assert parse_experiment(a) == parse_experiment(b)
    assert digest(parse_experiment(a)) == digest(parse_experiment(b))


def test_digest_covers_what_determines_the_result_only() -> None:
    d0 = digest(parse_experiment(FULL))
    for old, new in [("seed = 7", "seed = 8"), ("friction = 0.8", "friction = 0.9"),
                     ("max_evaluations = 500", "max_evaluations = 501"),
                     ('name = "full"', 'name = "full2"')]:
        assert digest(parse_experiment(FULL.replace(old, new))) != d0, old
    for old, new in [("count = 2", "count = 3"), ("enabled = false", "enabled = true"),
                     ("max_wall_s = 60", "max_wall_s = 90"),
                     ('description = "every section"', 'description = "other"'),
                     ('root = "/tmp/legbots-store"', 'root = "s3://bucket/store"')]:
        assert digest(parse_experiment(FULL.replace(old, new))) == d0, old
    assert "workers" not in identity(parse_experiment(FULL))
    assert run_id(parse_experiment(FULL)) == f"full-{d0[:12]}"


def test_digest_is_stable_across_processes() -> None:
    path = ROOT / "experiments" / "walk.toml"
    code = ("import sys; from legbots_core.experiment.parse import load_experiment; "
            "from legbots_core.experiment.model import digest; "
            "print(digest(load_experiment(sys.argv[1])))")
    outs = {subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                           text=True, check=True, cwd=ROOT,
                           env={"PYTHONHASHSEED": seed, "PATH": ""}).stdout.split()[-1]
            for seed in ("1", "2")}
    assert outs == {digest(load_experiment(path))}


def test_the_package_exports_what_the_one_module_did_and_left_nothing_at_the_old_paths(
) -> None:
    import legbots_core.experiment as package
    from legbots_core.experiment import model, parse
    for name in package.__all__:
        assert getattr(package, name) is getattr(model if name == "Experiment" else parse, name)
    core = Path(package.__file__).parents[1]
    assert not [p.name for p in core.glob("experiment*.py")]
