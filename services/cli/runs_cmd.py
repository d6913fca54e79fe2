"""``legbots runs``, ``legbots status RUN``, ``legbots best RUN``: what the ledgers hold."""

from __future__ import annotations

import json
import shlex
from typing import Annotated, Any

import typer
from rich.table import Column, Table

from legbots_core.errors import LegbotsError
from services.cli.common import StoreOpt, console, err_console, existing_root, user_errors
from services.runs import RunSummary, all_runs, resolve_run, summarize

RunArg = Annotated[str, typer.Argument(help="Run id, or its beginning (see `legbots runs`).")]


def _warn_fault(s: RunSummary) -> None:
    if s.fault is not None:
        err_console.print(f"warning: run {s.run_id}: ledger {s.fault}; its records are shown "
                          "as they stand", markup=False, highlight=False)


def _fmt(v: Any) -> str:
    return f"{v:.5g}" if isinstance(v, float) else str(v)


def _distance(s: RunSummary) -> str:
    if s.best is None:
        return "—"
    t = s.best.get("terms", {})
    if "x_mm" in t:
        return f"{t['x_mm']:.0f} mm"
    if "reached" in t:
        return f"{t['reached']:.0f}/4 checkpoints"
    return "—"


@user_errors
def runs(store: StoreOpt = None) -> None:
    """Every run in the store with its status and best score."""
    t = Table("status", "robot", "task", "evaluations", "best score", "best")
    t.columns.insert(0, Column("run", no_wrap=True))
    for s in all_runs(existing_root(store)):
        best = _fmt(s.best["score"]) if s.best else "—"
        t.add_row(s.run_id, s.status, str(s.meta.get("robot", "?")),
                  str(s.meta.get("task", "?")), str(s.evaluations), best, _distance(s))
    console.print(t)


@user_errors
def status(run: RunArg, store: StoreOpt = None) -> None:
    """A run's progress: generations, best score over time, failures."""
    root = existing_root(store)
    s = summarize(root, resolve_run(root, run))
    _warn_fault(s)
    console.print(f"[bold]{s.run_id}[/]: {s.status}, {s.evaluations} evaluations in "
                  f"{s.generations} generations, {s.failures} not ok", highlight=False)
    t = Table("generation", "run", "regime", "λ", "σ", "best so far", "generation best",
              "median")
    for k, g in enumerate(s.history[-15:], start=max(1, s.generations - 14)):
        t.add_row(str(k), _fmt(g.get("run")), str(g.get("regime")), _fmt(g.get("popsize")),
                  _fmt(g.get("sigma")), _fmt(g.get("best_f")), _fmt(g.get("generation_best")),
                  _fmt(g.get("generation_median")))
    console.print(t)
    if s.best is not None:
        console.print(f"best: {s.best['candidate_id']} score {_fmt(s.best['score'])} "
                      f"({_distance(s)})", highlight=False)


def replay_command(s: RunSummary) -> list[str]:
    """The ``legbots evaluate`` command that re-simulates the best evaluation."""
    assert s.best is not None
    exp = s.meta.get("experiment", {})
    robot_names = set(s.meta.get("robot_params") or [])
    task = exp.get("task", {})
    args = ["legbots", "evaluate", str(s.meta.get("robot", "?")),
            "--task", str(s.meta.get("task", "walk"))]
    if task.get("duration_s") is not None:
        args += ["--duration", f"{task['duration_s']:g}"]
    if not exp.get("simulation", {}).get("backlash", True):
        args.append("--no-backlash")
    for k, v in s.best.get("params", {}).items():
        flag = "--set" if k in robot_names else "--gait-set"
        args += [flag, f"{k}={v:.10g}"]
    return args


@user_errors
def best(run: RunArg, store: StoreOpt = None,
         as_json: Annotated[bool, typer.Option("--json", help="Machine-readable.")] = False,
         ) -> None:
    """The best evaluation of a run: parameters, score terms, commands to replay and export."""
    root = existing_root(store)
    run = resolve_run(root, run)
    s = summarize(root, run)
    _warn_fault(s)
    if s.best is None:
        raise LegbotsError(f"run {run!r} has no scored evaluation yet")
    b = s.best
    robot_names = set(s.meta.get("robot_params") or [])
    robot_vals = {k: v for k, v in b.get("params", {}).items() if k in robot_names}
    cmd = replay_command(s)
    export = ["legbots", "corpus", "export", str(s.meta.get("robot", "?")), "--out",
              f"{run}-best"] + [a for k, v in robot_vals.items()
                                for a in ("--set", f"{k}={v:g}")]
    if as_json:
        typer.echo(json.dumps({"run_id": run, "status": s.status, "best": b,
                               "replay": shlex.join(cmd), "export": shlex.join(export)},
                              indent=2))
        return
    console.print(f"[bold]{run}[/] best evaluation {b['candidate_id']}: score "
                  f"{_fmt(b['score'])} ({b.get('status')})", highlight=False)
    t = Table("parameter", "value")
    for k, v in b.get("params", {}).items():
        t.add_row(k + (" (robot)" if k in robot_names else ""), f"{v:.6g}")
    console.print(t)
    t = Table("term", "value")
    for k, v in b.get("terms", {}).items():
        t.add_row(k, _fmt(v))
    console.print(t)
    console.print("replay it:  " + shlex.join(cmd), highlight=False, soft_wrap=True)
    console.print("export it:  " + shlex.join(export), highlight=False, soft_wrap=True)
