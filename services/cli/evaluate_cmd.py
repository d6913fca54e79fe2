"""``legbots evaluate``: one simulation of a robot with a gait, its score terms and a verdict."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from components import corpus
from legbots_core.errors import LegbotsError
from legbots_core.experiment.parse import parse_simulation
from legbots_core.gait import check_gait_file, gait_from_values
from legbots_core.inputs import check_duration, check_seed, load_gait_file
from legbots_core.scores import Status
from legbots_core.sim.episode import task
from services import quantities
from services.cli.common import (
    StoreOpt,
    console,
    open_store,
    output_path,
    parse_assignments,
    user_errors,
)
from services.cli.errors import print_error
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
from store.recording import write_recording

RobotArg = Annotated[str, typer.Argument(help="Corpus id (r01) or path to a robot file.")]


def verdict(terms: dict[str, float], status: Status, score: float) -> str:
    """One line: distance, speed, energy, penalty (services.quantities.verdict)."""
    return quantities.verdict(terms, status.value, score)


def simulation_table(items: list[str] | None, no_backlash: bool = False) -> dict[str, Any]:
    """The ``[simulation]`` table of ``--sim-set KEY=VALUE`` items (a value is read as a
    TOML value, else as a string), checked by the experiment files' reader.

    Raises:
        LegbotsError: an item without ``=``; ExperimentError: an unknown key, a wrong
            type or a value out of range (``--sim-set: simulation.KEY: ...``).
    """
    table: dict[str, Any] = {"backlash": False} if no_backlash else {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise LegbotsError(f"--sim-set {item!r}: expected KEY=VALUE")
        try:
            value: Any = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # ik=stochastic, start=posture
        head, dot, tail = key.partition(".")
        if dot:
            sub = table.setdefault(head, {})
            if not isinstance(sub, dict):
                raise LegbotsError(f"--sim-set {item!r}: {head} is a setting, not a table")
            sub[tail] = value
        else:
            table[key] = value
    parse_simulation(table, "--sim-set")  # the workers' reader: named keys and ranges
    return table


@user_errors
def evaluate(
    robot: RobotArg,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Robot parameter NAME=VALUE (mm, degrees).")] = None,
    gait: Annotated[Path | None, typer.Option(
        "--gait", help="TOML file of gait parameters.")] = None,
    gait_set: Annotated[list[str] | None, typer.Option(
        "--gait-set", help="Gait parameter NAME=VALUE (after --gait).")] = None,
    task_name: Annotated[str, typer.Option(
        "--task", help="walk, walk-energy, checkpoints or checkpoints-energy.")] = "walk",
    duration: Annotated[float | None, typer.Option(
        "--duration", help="Episode length, s (default: 6 walk, 15 checkpoints; at most "
                           "600 unless $LEGBOTS_MAX_DURATION_S allows more).")] = None,
    no_backlash: Annotated[bool, typer.Option(
        "--no-backlash", help="Rigid joints (no free play).")] = False,
    sim_set: Annotated[list[str] | None, typer.Option(
        "--sim-set", help="A [simulation] setting KEY=VALUE as in an experiment file "
                          "(servo.KEY for [simulation.servo]; friction=0.8, ik=stochastic).")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the evaluation.")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    record: Annotated[Path | None, typer.Option(
        "--record", help="Keep the trajectory in a zarr group (DIR.zarr).")] = None,
    store: StoreOpt = None,
) -> None:
    """Simulate one robot with one gait and print the score terms and a verdict."""
    the_task = task(task_name, duration)
    check_duration(the_task.duration_s, "--duration")
    check_seed(seed, "--seed")
    if record is not None:
        output_path(record, "--record")
    spec = corpus.load(robot)
    gait_values = dict(spec.gait)  # the robot file's default gait, then --gait, --gait-set
    gait_values.update(load_gait_file(gait) if gait is not None else {})
    gait_values.update(parse_assignments(gait_set, "--gait-set"))
    values = spec.resolve(parse_assignments(set_))  # rounded, as a run's requests are
    simulation = simulation_table(sim_set, no_backlash)
    open_store(store)  # an empty --store or an unusable URL is an error of its own
    ctx = WorkerContext(store)
    try:  # compiled first, so a bad --set is an error, not a failed evaluation
        compiled, _, _ = ctx.robot(robot, values)
    finally:
        ctx.cache.store.flush_stats()  # for `legbots store info`
    if gait is not None:  # its names and ranges, now that the legs are known (file:line)
        check_gait_file(gait, len(compiled.legs))
    gait_from_values(len(compiled.legs), gait_values)  # a bad --gait-set is an error too
    req = EvalRequest("evaluate", robot, values, gait_values, task_name, the_task.duration_s,
                      simulation, seed)
    rec = evaluate_request(req, ctx, record=record is not None)  # as a run's workers do
    if rec.status is Status.FAILED:  # the simulation raised: say why, exit 1
        print_error(f"{spec.name}: the evaluation failed: {rec.error}")
        raise typer.Exit(1)
    if record is not None and rec.recording is not None:
        write_recording(record, rec.recording, {
            "robot": spec.name, "robot_params": dict(compiled.params), "gait": gait_values,
            "task": task_name, "seed": seed, "score": rec.score, "status": rec.status.value,
            "link_names": [link.name for link in compiled.links]})
    terms = dict(rec.terms)
    line = verdict(terms, rec.status, rec.score)
    if as_json:
        out: dict[str, Any] = {"robot": spec.name, "params": dict(compiled.params),
                               "gait": gait_values, "task": task_name, "seed": seed,
                               "score": rec.score, "status": rec.status.value, "terms": terms,
                               "timings": dict(rec.timings_s), "verdict": line}
        typer.echo(json.dumps(out, indent=2))
        return
    t = Table("term", "value", "unit")
    for k, v in terms.items():
        t.add_row(k, f"{v:.6g}", quantities.term_unit(k))
    console.print(t)
    console.print(f"[bold]{spec.name}[/] {line}", highlight=False)
