"""Executing prepared runs on Ray: one pool shared by every run, a live stream and a
coordinator per run, stepped together by a :class:`~services.campaign.scheduler.RunScheduler`.

See :mod:`services.campaign` for the phases; :mod:`services.campaign.prepare` checks a
run before anything here starts. One run is the case of one: its pool and actors are
named after it, as they always were.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from typing import Any

from legbots_core.errors import LegbotsError
from legbots_core.experiment.campaign import Run
from legbots_core.robot import RobotSpec
from services import actors, streaming
from services.campaign.prepare import (
    Options,
    Outcome,
    Prepared,
    Reporter,
    StartupInterrupted,
    WatchFn,
    prepare,
    store_flag,
)
from services.campaign.scheduler import PoolShare, RunScheduler
from services.campaign.warmup import Warmup
from services.coordinator import Coordinator, Progress


def submit_local(runs: Sequence[Run], options: Options, reporter: Reporter,
                 campaign: dict[str, Any] | None = None) -> list[Outcome]:
    """Run every run of a file at once on one embedded (or the job's) Ray; the outcomes
    in the file's order (a finished run's from its ledger, without Ray). ``campaign``
    (:func:`~services.campaign.prepare.campaign_of`) goes in each new run's ledger.

    Raises:
        StartupInterrupted: Ctrl-C before the runs started (what had started is
            stopped); a Ctrl-C while they run stops every one at a resumable point.
        LegbotsError: a run that cannot start (see :func:`prepare`), or runs with
            different stores; nothing has run.
    """
    try:
        robots: dict[str, tuple[RobotSpec, int]] = {}
        ready = [prepare(run, options, reporter, robots, campaign) for run in runs]
        todo = [p for p in ready if isinstance(p, Prepared)]
        if not todo:
            return [p for p in ready if isinstance(p, Outcome)]
        stores = sorted({p.root.url for p in todo})
        if len(stores) > 1:  # the workers compile through one store
            raise LegbotsError(f"the runs use {len(stores)} stores ({', '.join(stores)}): "
                               "one pool of workers compiles through one; give the campaign "
                               "one [store] root, or --store")
        warmup = Warmup(todo).start()  # the first generations compile while Ray starts
        try:
            rt = actors.connect(num_cpus=None, dashboard=options.dashboard,
                                dashboard_port=options.dashboard_port)
        except BaseException:
            warmup.stop()
            raise
    except KeyboardInterrupt:
        raise StartupInterrupted() from None
    try:
        done = {o.run_id: o for o in execute(todo, rt, options, reporter,
                                             before_serve=warmup.stop)}
    finally:
        warmup.stop()
        if rt.embedded:
            actors.shutdown(rt)
    return [done[p.run_id] if isinstance(p, Prepared) else p for p in ready]


def pool_name(todo: Sequence[Prepared]) -> str:
    """The shared pool's name (its actors are ``<name>-eval-<k>``): the run's id for one
    run, ``campaign-<digest of the run ids>`` for several."""
    if len(todo) == 1:
        return todo[0].run_id
    ids = "\n".join(sorted(p.run_id for p in todo))
    return f"campaign-{hashlib.sha256(ids.encode()).hexdigest()[:12]}"


def execute(todo: Sequence[Prepared], rt: actors.Runtime, options: Options,
            reporter: Reporter, before_serve: Callable[[], object] | None = None
            ) -> list[Outcome]:
    """Drive the prepared runs together on the connected Ray, on one pool of workers
    (the most any run asks for, at most the cluster's CPUs), until every run ends or
    Ctrl-C stops them all at a resumable point. ``before_serve`` is called once the pool
    and the coordinators exist, before the first evaluation is dispatched (it stops the
    :class:`~services.campaign.warmup.Warmup`)."""
    n = max(p.workers for p in todo)
    cpus = actors.cluster_cpus()
    if n > cpus:
        reporter.note(f"{n} workers asked, the cluster has {cpus} CPUs: using {cpus}")
        n = cpus
    shared = "" if len(todo) == 1 else f" (shared by {len(todo)} runs)"
    first = todo[0].experiment
    with ExitStack() as stack:
        lives: dict[str, streaming.RunStream] = {}
        for pr in todo:
            exp = pr.experiment
            reporter.note(f"run {pr.run_id} ({'resumed' if pr.resumed else 'new'}): "
                          f"{exp.robot.ref}, {exp.task.name}, dimension {pr.space.dimension}, "
                          f"{n} workers{shared}")
            if rt.dashboard_url and pr is todo[0]:
                reporter.note(actors.dashboard_line(rt.dashboard_url))
            reporter.note(f"run directory: {pr.run_path}")
            live = streaming.open_run_stream(exp.streaming.enabled, pr.run_id,
                                             exp.streaming.endpoint, options.stream)
            if live is not None:
                stack.callback(live.close)
                lives[pr.run_id] = live
                reporter.note(f"live: legbots view --connect {live.endpoint} --run {pr.run_id}")
        endpoint = next(iter(lives.values())).endpoint if lives else None
        pool = actors.EvaluatorPool(  # each run's evaluation time limit rides on its jobs
            pool_name(todo), n, stream_endpoint=endpoint, store_root=todo[0].root.url,
            shared=len(todo) > 1,
            stream_rates={"rate_hz": first.streaming.rate_hz,
                          "max_wall_hz": first.streaming.max_wall_hz})
        stack.callback(pool.close)
        watch = stack.enter_context(reporter.watch(
            [(p.run_id, p.experiment.budget.max_evaluations) for p in todo]))
        coords = [_coordinator(pr, pool, lives.get(pr.run_id), watch) for pr in todo]
        return _drive(todo, coords, pool, lives, reporter, before_serve)
    raise AssertionError("unreachable")  # ExitStack does not swallow exceptions


def _coordinator(pr: Prepared, pool: actors.EvaluatorPool, live: streaming.RunStream | None,
                 watch: WatchFn) -> Coordinator:
    rid = pr.run_id

    def on_progress(p: Progress) -> None:
        watch(rid, p)
        if live is not None:
            live.progress(p)

    return Coordinator(rid, pr.problem, pr.settings, PoolShare(pool.set_best, rid), pr.root,
                       pr.experiment.budget.max_wall_s, on_progress=on_progress,
                       meta=pr.meta())


def _drive(todo: Sequence[Prepared], coords: list[Coordinator], pool: actors.EvaluatorPool,
           lives: dict[str, streaming.RunStream], reporter: Reporter,
           before_serve: Callable[[], object] | None = None) -> list[Outcome]:
    """Step the coordinators on the pool; the outcomes (interrupted on Ctrl-C)."""
    scheduler = RunScheduler(coords, streamed=lives, timeouts={
        pr.run_id: pr.experiment.budget.evaluation_timeout_s for pr in todo})
    interrupted = False
    try:
        scheduler.start()
        if before_serve is not None:
            before_serve()
        pool.serve(scheduler)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        scheduler.close(not interrupted)
    return [_ended(pr, c, interrupted, reporter)
            for pr, c in zip(todo, coords, strict=True)]


def _ended(pr: Prepared, coord: Coordinator, interrupted: bool, reporter: Reporter) -> Outcome:
    """The outcome of a coordinator that stopped, with the notes it calls for."""
    if coord.rebuilt is not None:
        reporter.note(f"note: {coord.rebuilt}: the strategy was rebuilt from the ledger")
    flag = store_flag(pr.root)
    if interrupted:
        reporter.note(f"stopped at a resumable point: run `legbots submit "
                      f"{pr.experiment.source}{flag}` again to resume")
    st = coord.progress
    return Outcome(pr.run_id, str(pr.run_path), flag, st.best_score, st.best_terms,
                   st.best_candidate, st.evaluations, coord.finished and not interrupted,
                   interrupted)
