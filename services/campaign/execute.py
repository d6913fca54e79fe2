"""Executing prepared runs on Ray: the pool, the live stream, the coordinator.

See :mod:`services.campaign` for the phases; :mod:`services.campaign.prepare` checks a
run before anything here starts.
"""

from __future__ import annotations

from legbots_core.experiment.campaign import Run
from services import actors, streaming
from services.campaign.prepare import (
    Options,
    Outcome,
    Prepared,
    Reporter,
    StartupInterrupted,
    prepare,
    store_flag,
)
from services.coordinator import Coordinator, Progress


def run_local(run: Run, options: Options, reporter: Reporter) -> Outcome:
    """Run one experiment to its end on an embedded (or the job's) Ray.

    Raises:
        StartupInterrupted: Ctrl-C before the run started (what had started is stopped);
            a Ctrl-C during the run stops it at a resumable point instead.
    """
    try:
        prepared = prepare(run, options, reporter)
        if isinstance(prepared, Outcome):
            return prepared
        rt = actors.connect(num_cpus=None, dashboard=options.dashboard,
                            dashboard_port=options.dashboard_port)
    except KeyboardInterrupt:
        raise StartupInterrupted() from None
    try:
        return execute(prepared, rt, options, reporter)
    finally:
        if rt.embedded:
            actors.shutdown(rt)


def execute(pr: Prepared, rt: actors.Runtime, options: Options, reporter: Reporter) -> Outcome:
    """Drive one prepared run on the connected Ray, with a pool of its own."""
    exp, rid, root = pr.experiment, pr.run_id, pr.root
    n = pr.workers
    cpus = actors.cluster_cpus()
    if n > cpus:
        reporter.note(f"{n} workers asked, the cluster has {cpus} CPUs: using {cpus}")
        n = cpus
    reporter.note(f"run {rid} ({'resumed' if pr.resumed else 'new'}): {exp.robot.ref}, "
                  f"{exp.task.name}, dimension {pr.space.dimension}, {n} workers")
    if rt.dashboard_url:
        reporter.note(actors.dashboard_line(rt.dashboard_url))
    reporter.note(f"run directory: {pr.run_path}")
    live = streaming.open_run_stream(exp.streaming.enabled, rid, exp.streaming.endpoint,
                                     options.stream)
    if live is not None:
        reporter.note(f"live: legbots view --connect {live.endpoint} --run {rid}")
    pool = actors.EvaluatorPool(rid, n, stream_endpoint=live.endpoint if live else None,
                                store_root=root.url, timeout_s=exp.budget.evaluation_timeout_s,
                                stream_rates={"rate_hz": exp.streaming.rate_hz,
                                              "max_wall_hz": exp.streaming.max_wall_hz})
    interrupted = False
    coord: Coordinator | None = None
    strategy = None
    try:
        with reporter.watch(rid, exp.budget.max_evaluations) as show:
            def on_progress(p: Progress) -> None:
                show(p)
                if live is not None:
                    live.progress(p)

            coord = Coordinator(rid, pr.problem, pr.settings, pool, root, exp.budget.max_wall_s,
                                on_progress=on_progress, meta=pr.meta())
            strategy = coord.run()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        pool.close()
        if live is not None:
            live.close()
    assert coord is not None
    return _ended(pr, coord, bool(strategy and strategy.finished), interrupted, reporter)


def _ended(pr: Prepared, coord: Coordinator, finished: bool, interrupted: bool,
           reporter: Reporter) -> Outcome:
    """The outcome of a coordinator that stopped, with the notes it calls for."""
    if coord.rebuilt is not None:
        reporter.note(f"note: {coord.rebuilt}: the strategy was rebuilt from the ledger")
    flag = store_flag(pr.root)
    if interrupted:
        reporter.note(f"stopped at a resumable point: run `legbots submit "
                      f"{pr.experiment.source}{flag}` again to resume")
    st = coord.progress
    return Outcome(pr.run_id, str(pr.run_path), flag, st.best_score, st.best_terms,
                   st.best_candidate, st.evaluations, finished, interrupted)
