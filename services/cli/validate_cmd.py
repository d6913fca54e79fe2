"""``legbots validate FILE...``: check experiment and campaign files without running them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from components import corpus
from legbots_core.errors import LegbotsError
from legbots_core.experiment.binding import SearchSpace
from legbots_core.experiment.campaign import Run, load_runs
from legbots_core.experiment.model import (
    BudgetSection,
    digest,
    run_id,
    simulation_dict,
    to_dict,
)
from legbots_core.experiment.reader import InvalidValueError
from legbots_core.robot import RobotSpec
from legbots_core.sim.selfcheck import CHECK_PITCH_MM, FIX_HINT, SelfCheck, self_check
from legbots_core.solid import CompileSettings
from legbots_core.strategy.bipop import default_popsize
from services.campaign.checks import check_run
from services.cli.common import USER_ERROR, console, err_console, print_error

FilesArg = Annotated[list[Path], typer.Argument(
    help="Experiment or campaign files (TOML).", show_default=False)]


def _budget(b: BudgetSection) -> str:
    parts = [f"{b.max_evaluations} evaluations"] if b.max_evaluations is not None else []
    parts += [f"{b.max_wall_s:g} s"] if b.max_wall_s is not None else []
    parts += [f"at most {b.evaluation_timeout_s:g} s per evaluation"] \
        if b.evaluation_timeout_s is not None else []
    return ", ".join(parts)


Checks = dict[str, SelfCheck]


def check_start(run: Run, space: SearchSpace, spec: RobotSpec, checks: Checks) -> list[str]:
    """The run's robot at the experiment's defaults, self-checked (cached in ``checks``).

    Compiles the robot at the decoded defaults (the optimizer's ``x0 = "defaults"``:
    fixed and default robot values, the gait the experiment and the robot file give)
    at a coarse voxel pitch, which leaves the collision shapes unchanged, and asks
    the simulation's own world which links interpenetrate at the zero pose and at the
    posture (legbots_core.sim.selfcheck).

    Returns:
        Warnings: overlaps no deeper than ``max_start_overlap_mm`` (the run still runs).

    Raises:
        ExperimentError: an overlap deeper than ``max_start_overlap_mm``: every
            evaluation there is infeasible, the optimizer's start point included.
    """
    exp = run.experiment
    robot_values, gait_values = space.decode(space.defaults())
    key = json.dumps([exp.robot.ref, robot_values, gait_values,
                      simulation_dict(exp.simulation)], sort_keys=True)
    if key not in checks:
        pitch = CompileSettings(voxel_pitch_mm=CHECK_PITCH_MM)
        compiled = corpus.compile(spec, robot_values, pitch)
        checks[key] = self_check(compiled, gait_values, exp.simulation)
    res = checks[key]
    limit = exp.simulation.max_start_overlap_mm
    deep = res.deeper_than(limit)
    if deep:
        raise run.context.error(InvalidValueError, run.robot_key, (
            f"at the experiment's defaults {res.report(deep)}, deeper than "
            f"simulation.max_start_overlap_mm = {limit:g} mm: every such candidate is "
            f"infeasible; {FIX_HINT}"
            + ("" if not run.robot_key.startswith("campaign.") else f" (in run {exp.name})")))
    within = "the check is off" if limit is None else f"within {limit:g} mm"
    return [f"{escape(exp.name)}: at the defaults {escape(res.report())}, "
            f"{within} (simulation.max_start_overlap_mm)"] if res.overlaps else []


def _names(names: tuple[str, ...], limit: int = 12) -> str:
    shown = ", ".join(names[:limit])
    return shown + (", ..." if len(names) > limit else "")


def _summary(path: Path, rows: list[tuple[Run, SearchSpace, int]]) -> None:
    plural = "s" if len(rows) != 1 else ""
    lines = [f"[bold]{escape(str(path))}[/]: {len(rows)} run{plural}, valid"]
    for run, space, legs in rows:
        e, o = run.experiment, run.experiment.optimizer
        fixed = [f"{n} = {v:g}" for n, v in (*e.robot.fixed, *e.gait.fixed)]
        popsize = o.popsize or default_popsize(space.dimension)
        regime = "BIPOP" if o.bipop else "IPOP"
        optimizer = {"bipop": f"{regime} CMA-ES, {o.restarts} restarts",
                     "optuna-cmaes": f"Optuna's CMA-ES ({regime} restarts)",
                     "tpe": "Optuna's TPE", "nsga2": "Optuna's NSGA-II",
                     "random": "random search"}[o.name]
        goal = f"objectives {', '.join(e.task.objectives)}" if e.task.objectives \
            else f"score {e.task.score}"
        text = [
            f"  [bold]{escape(e.name)}[/]  (run id {escape(run_id(e))})",
            f"    robot   {e.robot.ref} ({legs} legs)",
            f"    task    {e.task.name}: {e.task.duration_s:g} s, {goal}",
            f"    search  d = {space.dimension}: {space.morphology.dim} body "
            f"({_names(space.morphology.names) or 'none'}) + {space.gait.dim} gait "
            f"({_names(space.gait.names) or 'none'})",
            f"    fixed   {', '.join(fixed) or 'none'}",
            f"    budget  {_budget(e.budget)}; {optimizer}, population {popsize}, "
            f"seed {e.seed}",
        ]
        lines += [text[0], *(escape(t) for t in text[1:])]
    console.print("\n".join(lines), highlight=False, soft_wrap=True)


def _json_rows(path: Path, rows: list[tuple[Run, SearchSpace, int]]) -> list[dict[str, Any]]:
    return [{"file": str(path), "run_id": run_id(run.experiment),
             "digest": digest(run.experiment), "legs": legs, "dimension": space.dimension,
             "morphology": list(space.morphology.names), "gait": list(space.gait.names),
             "experiment": to_dict(run.experiment)} for run, space, legs in rows]


def validate(
    files: FilesArg,
    as_json: Annotated[bool, typer.Option(
        "--json", help="Print every valid run as JSON (run id, digest, search space, "
                       "the experiment with its defaults).")] = False,
    no_self_check: Annotated[bool, typer.Option(
        "--no-self-check", help="Skip compiling each robot to check that its links do not "
                                "interpenetrate at the defaults (about 1 s a robot).")] = False,
) -> None:
    """Check experiment or campaign files without running them.

    Prints every run (robot, task, dimension of the search space, budget, run id), or
    the first error of each file; exits with status 2 if any file is invalid. Each
    run's robot is compiled at the experiment's defaults and checked in the
    simulation's own world: links interpenetrating deeper than
    ``max_start_overlap_mm`` at the zero pose or the posture are an error (every
    evaluation there would be infeasible), shallower ones a warning.
    """
    failed = 0
    robots: dict[str, tuple[RobotSpec, int]] = {}
    checks: Checks = {}
    out: list[dict[str, Any]] = []
    for path in files:
        try:
            runs = load_runs(path)
            rows = [(run, *check_run(run, robots)) for run in runs]
            warnings = [] if no_self_check else [
                w for run, space, _ in rows
                for w in check_start(run, space, robots[run.experiment.robot.ref][0], checks)]
        except LegbotsError as e:
            print_error(str(e))
            failed += 1
            continue
        for w in warnings:
            err_console.print(f"[bold yellow]warning:[/] {escape(str(path))}: {w}",
                              highlight=False, soft_wrap=True)
        if as_json:
            out += _json_rows(path, rows)
        else:
            _summary(path, rows)
    if as_json:
        typer.echo(json.dumps(out, indent=2, sort_keys=True))
    if failed:
        raise typer.Exit(USER_ERROR)
