"""The optimization service: throughput with 1 and 2 actors against a serial loop, overhead.

Issue [service]: evaluations per second for r01 6 s episodes (backlash on, the
defaults) with 1 and 2 evaluator actors against a serial in-process loop over
the same requests (parallel efficiency = serial time / (workers × pool time),
target ≥ 0.95 at 2 workers), and the coordinator's own cost per evaluation
(ask, decode, memo lookup, tell, ledger, checkpoint) with a pool that answers
at once, as a fraction of one evaluation (target ≤ 1 %).

The requests differ in length (a gait that falls steps faster or slower), so
part of the lost efficiency is the schedule, not the service: the pool hands
requests out in order to whichever actor is free, and with the serial
durations that schedule alone has a makespan (``schedule_bound_s``); its
efficiency is the best any pool could reach on these requests, and
``pool_vs_schedule`` = schedule bound / pool time is what the service itself
achieves against it.

End to end (issue [sim-speed]): the quick start as ``legbots submit`` runs it, its
evaluations per second per core against the sum of their simulation time, and where the
rest of the workers' capacity went (:func:`timeline.timeline`); then two quick starts
(seeds 1 and 2) as one campaign on the same 2 workers, where neither run's generation end
idles a worker while the other run has work.
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from legbots_core.experiment.binding import strategy_settings
from legbots_core.experiment.campaign import parse_runs
from legbots_core.experiment.model import run_id, simulation_dict
from services import actors
from services.analysis import timing
from services.campaign.checks import check_run
from services.campaign.execute import submit_local
from services.campaign.prepare import Options, SilentReporter
from services.coordinator import Coordinator, Problem
from services.evaluation import EvalRecord, EvalRequest, WorkerContext, evaluate_request
from tests.benchmarks import timeline
from tests.benchmarks.common import write
from tests.support import free_endpoint

EXPERIMENT = """
[experiment]
name = "bench"
seed = 2
[robot]
id = "r01"
[robot.fixed]
BODY = 20
L1 = 45
L2 = 65
L3 = 75
[task]
name = "walk"
[budget]
max_evaluations = 200
"""
N = 10
QUICKSTART = Path(__file__).parents[2] / "experiments" / "quickstart.toml"
E2E_WORKERS = 2
CAMPAIGN_SEEDS = (1, 2)
"""The campaign case: the quick start with two seeds at once, on the same 2 workers."""


def requests(problem: Problem, n: int) -> list[EvalRequest]:
    rng = np.random.default_rng(4)
    out = []
    for k in range(n):
        x = tuple(float(v) for v in np.clip(0.5 + 0.15 * rng.standard_normal(problem.dimension),
                                            0, 1))
        robot, gait = problem.decode(x)
        out.append(EvalRequest(f"b{k:03d}", problem.robot, robot, gait, problem.task, None,
                               dict(problem.simulation), 1))
    return out


class InstantPool:
    """Answers every request at once with a precomputed record (coordinator cost only)."""

    def __init__(self, record: EvalRecord) -> None:
        self.record = record

    def run(self, reqs: list[EvalRequest], on_result: Any = None,
            on_event: Any = None) -> dict[str, Any]:
        out = {}
        for r in reqs:
            rec = replace(self.record, candidate_id=r.candidate_id, memo_key=r.memo_key(),
                          score=float(hash(r.candidate_id) % 1000) / 1000.0)
            out[r.candidate_id] = rec
            if on_result is not None:
                on_result(rec)
        return out

    def set_best(self, score: float) -> None:
        pass


def quickstart_runs(seeds: tuple[int, ...]) -> list[Any]:
    """The quick start's run with each experiment seed of ``seeds`` (one run each)."""
    text = QUICKSTART.read_text()
    assert "\nseed = 1\n" in text
    return [parse_runs(text.replace("\nseed = 1\n", f"\nseed = {s}\n"), str(QUICKSTART))[0]
            for s in seeds]


def end_to_end(store: Path, dashboard: bool = False, seeds: tuple[int, ...] = (1,)
               ) -> dict[str, Any]:
    """The quick start through the service: wall, throughput, the time it spent off the
    simulation, the timeline split of the worker capacity (:func:`timeline.timeline`) and
    the CPU of every process of the run by role (:class:`timeline.CpuSampler`). Several
    ``seeds``: that many quick starts as one campaign, sharing the 2 workers (what
    ``legbots submit`` does with a campaign file), where one run's generation end is not
    the workers' barrier."""
    runs = quickstart_runs(seeds)
    sampler = timeline.CpuSampler()
    sampler.start()
    connect, marks = actors.connect, {}

    def timed_connect(*args: Any, **kwargs: Any) -> actors.Runtime:
        """actors.connect, noting when Ray is up (the start-up's first part)."""
        marks["ray_up_unix"] = time.time()  # the run checked and prepared by now
        rt = connect(*args, **kwargs)
        marks["ray_up_s"] = time.time() - marks["ray_up_unix"]
        return rt

    actors.connect = timed_connect  # the one name submit_local calls it by
    t0u, t = time.time(), time.perf_counter()
    try:
        outcomes = submit_local(runs, Options(store=str(store), workers=E2E_WORKERS,
                                              dashboard=dashboard,
                                              dashboard_port=actors.free_port()
                                              if dashboard else None,
                                              stream=free_endpoint()),
                                SilentReporter())
    finally:
        actors.connect = connect
    wall = time.perf_counter() - t
    t1u = time.time()
    sampler.stop()
    evals = [{**r, "run": o.run_id} for o in outcomes
             for r in map(json.loads, (Path(o.run_dir) / "ledger.jsonl").read_text().splitlines())
             if r.get("type") == "evaluation"]
    sums = {k: sum(float((r.get("timings_s") or {}).get(k, 0.0)) for r in evals)
            for k in ("compile_s", "setup_s", "sim_s", "stream_s", "total_s", "worker_s",
                      "worker_cpu_s")}
    core_s = wall * E2E_WORKERS
    n = len(evals)
    cpu = sampler.by_role()
    return {"evaluations": n, "runs": len(runs), "workers": E2E_WORKERS, "wall_s": wall,
            "dashboard": dashboard,
            "evals_per_s": n / wall, "evals_per_s_per_core": n / core_s,
            "sim_only_evals_per_s_per_core": n / sums["sim_s"] if sums["sim_s"] else None,
            "sums_s": sums, "overhead": 1.0 - sums["sim_s"] / core_s,
            "split": {"compile": sums["compile_s"] / core_s, "setup": sums["setup_s"] / core_s,
                      "worker_rest": (sums["total_s"] - sums["compile_s"] - sums["setup_s"]
                                      - sums["sim_s"]) / core_s,
                      "outside_workers": 1.0 - sums["total_s"] / core_s},
            "timeline": timeline.timeline(evals, t0u, t1u, E2E_WORKERS),
            "barrier_floor_core_s": timeline.barrier_floor(evals, E2E_WORKERS)
            if len(runs) == 1 else None,
            "startup_split_s": startup_split(evals, t0u, marks),
            "cpu_s_by_role": cpu, "cpu_s_total": sum(cpu.values()),
            "machine_busy_cpu_s": sampler.machine_busy_s(),
            "statuses": {s: sum(r["status"] == s for r in evals)
                         for s in sorted({r["status"] for r in evals})},
            "by_status": timing.by_status(evals)}


def startup_split(evals: list[dict[str, Any]], t0_unix: float, marks: dict[str, float]
                  ) -> dict[str, float]:
    """The start-up in three: checking and preparing the run (until ``actors.connect`` is
    called), Ray's start (``connect``), and the rest until the first evaluation begins
    (the live stream, the actors' start, the ledger opened, the first ask, the dispatch)."""
    starts = [float(e["timings_s"]["start_unix"]) for e in evals
              if "start_unix" in (e.get("timings_s") or {})]
    if not starts or "ray_up_unix" not in marks:
        return {}
    prepare = marks["ray_up_unix"] - t0_unix
    return {"prepare_s": prepare, "ray_s": marks["ray_up_s"],
            "actors_to_first_evaluation_s": min(starts) - t0_unix - prepare
            - marks["ray_up_s"]}


def print_end_to_end(e2e: dict[str, Any]) -> None:
    """The end-to-end figures, a few lines."""
    sp = e2e["split"]
    what = "quick start" if e2e["runs"] == 1 else f"{e2e['runs']} quick starts sharing the pool"
    print(f"{what} end to end: {e2e['evaluations']} evaluations in {e2e['wall_s']:.1f} s on "
          f"{e2e['workers']} workers = {e2e['evals_per_s']:.3f}/s, "
          f"{e2e['evals_per_s_per_core']:.3f}/s per core; simulation alone "
          f"{e2e['sim_only_evals_per_s_per_core']:.3f}/s per core; off the simulation "
          f"{e2e['overhead']:.1%} of the total (target ≤ 5 %): compile {sp['compile']:.1%}, "
          f"setup {sp['setup']:.1%}, rest of the worker {sp['worker_rest']:.1%}, outside the "
          f"workers (Ray start, schedule, coordinator, ledger, display) "
          f"{sp['outside_workers']:.1%}; statuses {e2e['statuses']}")
    tl = e2e["timeline"]
    if tl:
        print(f"timeline: start-up {tl['startup_s']:.1f} s (Ray, actors, first ask), steady "
              f"{tl['steady_s']:.1f} s ({tl['steady_evals_per_s_per_core']:.3f} evaluations/s "
              f"per core), teardown {tl['teardown_s']:.1f} s; worker CPU "
              f"{tl['worker_cpu_s']:.1f} s of {tl['worker_wall_s']:.1f} s in calls")
        su = e2e.get("startup_split_s") or {}
        if su:
            print(f"  start-up: prepare {su['prepare_s']:.1f} s, Ray {su['ray_s']:.1f} s, "
                  f"actors to the first evaluation {su['actors_to_first_evaluation_s']:.1f} s")
        fr, st = tl["fractions"], tl["steady"]
        print(f"  off the simulation (simulation = the steps, the frame callback excluded): "
              f"{1 - fr['simulation']:.1%} with start-up and teardown, "
              f"{1 - fr['simulation'] - fr['compile']:.1%} of it not compile; in the "
              f"steady window {1 - st['simulation']:.1%}, "
              f"{1 - st['simulation'] - st['compile']:.1%} not compile")
        print("  of workers x wall: " + timeline.fmt_fractions(tl["fractions"]))
        print("  of workers x steady window: " + timeline.fmt_fractions(tl["steady"]))
        if tl["generations"]:
            print("  barrier idle s / evaluations, per generation: " + " ".join(
                f"{g['barrier_idle_s']:.2f}/{g['evaluations']}" for g in tl["generations"]))
        floor = e2e.get("barrier_floor_core_s")
        if floor:
            print(f"  the barrier replayed from the worker times: {floor['ask_order']:.1f} core s "
                  f"in ask order, {floor['longest_first']:.1f} had every duration been known "
                  f"in advance (longest first)")
    cap = e2e["wall_s"] * e2e["workers"]
    print(f"CPU s by process (of {cap:.0f} core s; machine busy "
          f"{e2e['machine_busy_cpu_s'] or 0:.0f} s, all users): " + ", ".join(
              f"{k} {v:.1f}" for k, v in e2e["cpu_s_by_role"].items()))
    print("wall per evaluation by status: " + "; ".join(
        f"{s} n={v['count']} median {v['median_s']:.2f} s p90 {v['p90_s']:.2f} s "
        f"share {v['share']:.1%}" for s, v in e2e["by_status"].items()))


def main(out_dir: Path) -> dict[str, Any]:
    (run,) = parse_runs(EXPERIMENT, "bench.toml")
    exp = run.experiment
    space, _ = check_run(run, {})
    problem = Problem(exp.robot.ref, space, exp.task.name, exp.task.duration_s,
                      simulation_dict(exp.simulation), exp.seed)
    reqs = requests(problem, N)
    with tempfile.TemporaryDirectory() as tmp:
        ctx = WorkerContext(str(Path(tmp) / "store"))
        evaluate_request(reqs[0], ctx)  # compile once (warm, as actors)
        t = time.perf_counter()
        serial, durations = [], []
        for r in reqs:
            t1 = time.perf_counter()
            serial.append(evaluate_request(r, ctx))
            durations.append(time.perf_counter() - t1)
        t_serial = time.perf_counter() - t
        rows = [{"workers": 0, "label": "serial in-process", "wall_s": t_serial,
                 "evals_per_s": N / t_serial, "efficiency": 1.0}]
        rt = actors.connect(num_cpus=2, dashboard=False)
        try:
            for workers in (1, 2):
                pool = actors.EvaluatorPool(f"bench-{workers}", workers,
                                            store_root=str(Path(tmp) / "store"))
                actors.wait_until_ready(pool)
                pool.run([replace(reqs[0], candidate_id=f"warm{k}") for k in range(workers)])
                t = time.perf_counter()
                got = pool.run(reqs)
                wall = time.perf_counter() - t
                pool.close()
                same = all(got[r.candidate_id].score == s.score
                           for r, s in zip(reqs, serial, strict=True))
                bound = timeline.list_makespan(durations, workers)
                rows.append({"workers": workers, "label": f"{workers} actor(s)", "wall_s": wall,
                             "evals_per_s": N / wall,
                             "efficiency": t_serial / (workers * wall), "same_scores": same,
                             "schedule_bound_s": bound,
                             "schedule_efficiency": t_serial / (workers * bound),
                             "pool_vs_schedule": bound / wall})
        finally:
            actors.shutdown(rt)
        eval_s = t_serial / N
        record = serial[0]
        settings = strategy_settings(exp, space)
        coord = Coordinator(run_id(exp), problem, settings, InstantPool(record), Path(tmp))
        t = time.perf_counter()
        st = coord.run()
        t_coord = time.perf_counter() - t
        per_eval = t_coord / st.status.evaluations
        e2e = end_to_end(Path(tmp) / "quickstart-store")
        campaign = end_to_end(Path(tmp) / "campaign-store", seeds=CAMPAIGN_SEEDS)
    print(f"{'':22} {'wall s':>8} {'evals/s':>8} {'efficiency':>10} {'schedule s':>10} "
          f"{'sched. eff.':>11} {'pool/sched.':>11}")
    for row in rows:
        extra = (f" {row['schedule_bound_s']:10.2f} {row['schedule_efficiency']:11.3f} "
                 f"{row['pool_vs_schedule']:11.3f}" if row["workers"] else "")
        print(f"{row['label']:22} {row['wall_s']:8.2f} {row['evals_per_s']:8.2f} "
              f"{row['efficiency']:10.3f}{extra}")
    print("request durations (serial, s): " + " ".join(f"{d:.2f}" for d in durations))
    print(f"one evaluation (r01, 6 s, backlash): {eval_s:.3f} s; coordinator overhead "
          f"{per_eval * 1e3:.2f} ms per evaluation = {per_eval / eval_s:.2%} of an evaluation "
          f"({st.status.evaluations} evaluations)")
    print_end_to_end(e2e)
    print_end_to_end(campaign)
    figures = {"rows": rows, "durations_s": durations, "evaluation_s": eval_s,
               "end_to_end": e2e, "campaign_end_to_end": campaign,
               "coordinator_ms_per_eval": per_eval * 1e3,
               "coordinator_fraction": per_eval / eval_s, "requests": N}
    write(out_dir, "service", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
