"""``legbots submit``: run an experiment locally (embedded Ray) or on a cluster (Ray Jobs)."""

from __future__ import annotations

import hashlib
import math
import os
import shlex
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.live import Live
from rich.markup import escape

from legbots_core.errors import LegbotsError
from legbots_core.experiment.binding import strategy_settings
from legbots_core.experiment.campaign import Run, load_runs
from legbots_core.experiment.model import Experiment, run_id, simulation_dict, to_dict
from legbots_core.robot.spec import spec_digest
from services import actors, streaming
from services.cli.common import StoreOpt, console, err_console, user_errors
from services.cli.validate_cmd import check_run
from services.coordinator import Coordinator, Problem
from services.progress import Display, PlainProgress
from services.quantities import physical
from services.runs import RunSummary, run_status, summarize
from store import ledger as ledgers
from store.roots import FsspecRoot, LocalRoot, open_root


def store_root(store: str | None, exp: Experiment) -> LocalRoot | FsspecRoot:
    """The root holding artifacts and run ledgers (a directory is created)."""
    root = open_root(store or exp.store_root)
    if root.local is not None:
        root.local.mkdir(parents=True, exist_ok=True)
    return root


def _workers(exp: Experiment, override: int | None) -> int:
    if override is not None:
        return max(1, override)
    if exp.workers == "auto":
        return max(1, os.cpu_count() or 1)
    return int(exp.workers)


def store_flag(root: LocalRoot | FsspecRoot) -> str:
    """`` --store ROOT`` for the follow-up commands printed, unless ``root`` is the one
    they open without it (``$LEGBOTS_STORE`` or the default)."""
    return "" if root.url == open_root(None).url else f" --store {shlex.quote(root.url)}"


def check_ledger(root: LocalRoot | FsspecRoot, rid: str, repair: bool) -> None:
    """Resume only from a ledger whose chain holds: refuse, or (``repair``) cut it back.

    Repairing copies the whole ledger aside and keeps the records before the first one
    that does not verify; the run goes on from there (what was cut is evaluated again).

    Raises:
        LegbotsError: the chain does not hold and ``repair`` is false (one line: the
            ledger file and line, what is wrong, how to go on).
    """
    fault = ledgers.verify(root, rid).fault
    if fault is None:
        return
    if not repair:
        raise LegbotsError(f"run {rid}: ledger {fault}; resubmit with --repair-ledger to "
                           f"resume from the {fault.seq} records before it (the ledger is "
                           "kept aside), or with --restart")
    with ledgers.LedgerWriter(root, rid, repair=True) as w:
        fault, aside = w.repaired or (fault, "")
    console.print(escape(f"warning: run {rid}: ledger {fault}; resuming from the {fault.seq} "
                         f"records before it (the whole ledger was kept as {aside})"),
                  highlight=False)


def _finished(s: RunSummary, root: LocalRoot | FsspecRoot, run_path: str
              ) -> dict[str, Any] | None:
    """The summary of a finished run, from its ledger (None if the run is not finished).

    The run id holds the budget, so a finished run has nothing left to evaluate:
    submitting it again prints its result without starting Ray.
    """
    rid = s.run_id
    if s.status != "finished":
        return None
    console.print(f"run [bold]{rid}[/] (resumed): finished already, nothing to evaluate; "
                  "its ledger holds the result", highlight=False)
    best = s.best or {}
    return {"run_id": rid, "run_dir": str(run_path), "store_flag": store_flag(root),
            "best_score": best.get("score", math.inf), "best_terms": best.get("terms") or {},
            "best_candidate": best.get("candidate_id", ""), "evaluations": s.evaluations,
            "finished": True, "interrupted": False}


def check_robot(s: RunSummary, robot: str, digest: str) -> None:
    """Resume only with the robot file the run started with (its :func:`spec_digest`).

    The run id names the robot, not what its file says: a run resumed after the file
    changed would mix two robots in one ledger and one search. A ledger from before
    runs recorded the digest is resumed as it is.

    Raises:
        LegbotsError: the run recorded another digest.
    """
    recorded = s.meta.get("robot_digest")
    if recorded is not None and recorded != digest:
        raise LegbotsError(f"run {s.run_id}: robot {robot}'s file changed since the run started "
                           f"(parameters, nodes or default gait: digest {digest[:12]}, the "
                           f"run has {str(recorded)[:12]}); resuming would mix two robots: "
                           "submit with --restart to start it afresh, or give the experiment "
                           "another name to keep both")


class StartupInterrupted(Exception):
    """Ctrl-C before the run started (while Ray was starting): nothing was evaluated."""


def run_local(run: Run, store: str | None, restart: bool, workers: int | None,
              dashboard: bool, quiet: bool, stream: str | None = None,
              dashboard_port: int | None = None, repair_ledger: bool = False
              ) -> dict[str, Any]:
    """Run one experiment to its end on an embedded (or the job's) Ray; returns a summary.

    Raises:
        StartupInterrupted: Ctrl-C before the run started (what had started is stopped);
            a Ctrl-C during the run stops it at a resumable point instead.
    """
    exp = run.experiment
    try:
        robots: dict[str, Any] = {}
        space, _ = check_run(run, robots)
        robot_digest = spec_digest(robots[exp.robot.ref][0])
        settings = strategy_settings(exp, space)
        rid = run_id(exp)
        root = store_root(store, exp)
        run_path = ledgers.describe(root, rid)
        if restart and ledgers.exists(root, rid):
            if run_status(root, rid) == "running":
                raise LegbotsError(f"run {rid} is running (its ledger is locked): stop it "
                                   "before --restart")
            ledgers.remove(root, rid)
        resumed = ledgers.exists(root, rid)
        if resumed:
            check_ledger(root, rid, repair_ledger)
            summary = summarize(root, rid)  # the ledger, read once for both checks
            check_robot(summary, exp.robot.ref, robot_digest)
            done = _finished(summary, root, run_path)
            if done is not None:  # no Ray to start: the ledger has the result
                return done
        problem = Problem(exp.robot.ref, space, exp.task.name, exp.task.duration_s,
                          _simulation_table(exp), exp.seed, exp.task.objectives)
        rt = actors.connect(num_cpus=None, dashboard=dashboard, dashboard_port=dashboard_port)
    except KeyboardInterrupt:
        raise StartupInterrupted() from None
    try:
        return _run_connected(run, rt, root, rid, run_path, resumed, problem, settings, space,
                              _workers(exp, workers), quiet, stream, robot_digest)
    finally:
        if rt.embedded:
            actors.shutdown(rt)


def _run_connected(run: Run, rt: actors.Runtime, root: LocalRoot | FsspecRoot, rid: str,
                   run_path: str,
                   resumed: bool, problem: Problem, settings: Any, space: Any, n: int,
                   quiet: bool, stream: str | None, robot_digest: str) -> dict[str, Any]:
    exp = run.experiment
    cpus = actors.cluster_cpus()
    if n > cpus:
        console.print(f"{n} workers asked, the cluster has {cpus} CPUs: using {cpus}",
                      highlight=False)
        n = cpus
    console.print(f"run [bold]{rid}[/] ({'resumed' if resumed else 'new'}): {exp.robot.ref}, "
                  f"{exp.task.name}, dimension {space.dimension}, {n} workers", highlight=False)
    if rt.dashboard_url:
        console.print(actors.dashboard_line(rt.dashboard_url), highlight=False)
    console.print(f"run directory: {run_path}", highlight=False)
    live = streaming.open_run_stream(exp.streaming.enabled, rid, exp.streaming.endpoint, stream)
    if live is not None:
        console.print(f"live: legbots view --connect {live.endpoint} --run {rid}", highlight=False)
    pool = actors.EvaluatorPool(rid, n, stream_endpoint=live.endpoint if live else None,
                                store_root=root.url, timeout_s=exp.budget.evaluation_timeout_s,
                                stream_rates={"rate_hz": exp.streaming.rate_hz,
                                              "max_wall_hz": exp.streaming.max_wall_hz})
    # a terminal gets the live display; a log or a pipe gets one plain line per generation
    live_display = not quiet and console.is_terminal
    display: Display | PlainProgress = (
        Display(rid, exp.budget.max_evaluations) if live_display else PlainProgress(
            rid, exp.budget.max_evaluations,
            lambda line: console.print(line, markup=False, highlight=False, soft_wrap=True)))

    def on_progress(p: Any) -> None:
        if not quiet:
            display.update(p)
        if live is not None:
            live.progress(p)

    coord = Coordinator(rid, problem, settings, pool, root, exp.budget.max_wall_s,
                        on_progress=on_progress,
                        meta={"experiment": to_dict(exp), "source": exp.source,
                              "robot_digest": robot_digest,
                              "robot_params": list(space.morphology.names)
                              + [n for n, _ in space.morphology_fixed]})
    interrupted = False
    try:
        if isinstance(display, Display):
            with Live(display, console=console, refresh_per_second=4, transient=False):
                strategy = coord.run()
        else:
            strategy = coord.run()
    except KeyboardInterrupt:
        interrupted = True
        strategy = None
    finally:
        pool.close()
        if live is not None:
            live.close()
    st = coord.progress
    if coord.rebuilt is not None:
        console.print(f"note: {coord.rebuilt}: the strategy was rebuilt from the ledger",
                      highlight=False)
    if interrupted:
        console.print(f"stopped at a resumable point: run `legbots submit {exp.source}"
                      f"{store_flag(root)}` again to resume", highlight=False)
    summary = {"run_id": rid, "run_dir": str(run_path), "store_flag": store_flag(root),
               "best_score": st.best_score,
               "best_terms": st.best_terms, "best_candidate": st.best_candidate,
               "evaluations": st.evaluations, "finished": bool(strategy and strategy.finished),
               "interrupted": interrupted}
    return summary


def _simulation_table(exp: Experiment) -> dict[str, Any]:
    return simulation_dict(exp.simulation)


@user_errors
def submit(
    file: Annotated[Path, typer.Argument(help="Experiment or campaign file (TOML).")],
    address: Annotated[str | None, typer.Option(
        "--address", help="Ray dashboard of a cluster, http://HOST:8265 (submits a Ray Job).")
    ] = None,
    restart: Annotated[bool, typer.Option(
        "--restart", help="Start afresh instead of resuming.")] = False,
    repair_ledger: Annotated[bool, typer.Option(
        "--repair-ledger", help="Resume a run whose ledger does not verify from the records "
        "before the first bad one (the ledger is kept aside as ledger.jsonl.corrupt-N).")
    ] = False,
    workers: Annotated[int | None, typer.Option(
        "--workers", help="Evaluator actors (default: the experiment's).")] = None,
    store: StoreOpt = None,
    no_dashboard: Annotated[bool, typer.Option(
        "--no-dashboard", help="Do not start the Ray dashboard.")] = False,
    dashboard_port: Annotated[int, typer.Option(
        "--dashboard-port", min=0, max=65535,
        help="Port of the embedded Ray's dashboard on 127.0.0.1 (0: 8265 when free, else "
        "a free one; a port in use is an error).")] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", help="No live display.")] = False,
    stream: Annotated[str | None, typer.Option(
        "--stream", help="zenoh endpoint to listen on for viewers (default: $LEGBOTS_ZENOH, "
        "then the experiment's [streaming], tcp/127.0.0.1:7447).")] = None,
) -> None:
    """Run an experiment; submitting the same experiment again resumes it."""
    runs = load_runs(file)
    if address is not None:
        for run in runs:
            check_run(run, {})
        rid = run_id(runs[0].experiment) if len(runs) == 1 else \
            f"{file.stem}-{hashlib.sha256(file.read_bytes()).hexdigest()[:12]}"
        args = ["legbots", "submit", file.name]  # the job's log: one line per generation
        if restart:
            args.append("--restart")
        if repair_ledger:
            args.append("--repair-ledger")
        if store:
            args += ["--store", store]
        if workers is not None:
            args += ["--workers", str(workers)]
        sid = actors.submit_job(address, shlex.join(args), rid,
                                working_dir=str(file.resolve().parent))
        console.print(f"submitted {len(runs)} run(s) as Ray job {sid}; follow it with\n"
                      f"  RAY_ADDRESS={address} ray job logs --follow {sid}\n"
                      f"  legbots runs{' --store ' + shlex.quote(store) if store else ''}",
                      highlight=False)
        return
    for run in runs:
        try:
            s = run_local(run, store, restart, workers, not no_dashboard, quiet, stream,
                          dashboard_port or None, repair_ledger)
        except StartupInterrupted:
            err_console.print(f"interrupted while starting Ray: run {run_id(run.experiment)} "
                              "did not start, nothing was evaluated", highlight=False)
            raise typer.Exit(130) from None
        if s["interrupted"]:
            raise typer.Exit(130)
        best = s["best_terms"]
        console.print(f"\n[bold]{s['run_id']}[/]: {s['evaluations']} evaluations, best score "
                      f"{s['best_score']:.5g}", highlight=False)
        if "x_mm" in best:
            console.print(f"  best walk: {best['x_mm']:.0f} mm forward in "
                          f"{best['duration_s']:.0f} s ({best['speed_mm_s']:.0f} mm/s), energy "
                          f"{best['energy_nms']:.2f} N·m·s, contact impulse "
                          f"{best['impulse_ns']:.2f} N·s", highlight=False)
        elif "reached" in best:
            console.print(f"  best: {physical(best)}", highlight=False)
        console.print(f"  results: {s['run_dir']}\n  next: legbots best {s['run_id']}"
                      f"{s['store_flag']}   "
                      f"(parameters, and the commands to replay or export it)",
                      highlight=False, soft_wrap=True)  # a command to copy: never wrapped
