"""Campaigns that fill a cluster: many runs on one shared pool, against one run at a time.

Issue [scale] item 6. A campaign of as many runs as workers (the r01 gait search of the
tiny test experiment with a budget of 40, one seed each, population 8 + x0) on a local
Ray declared with more CPUs than the machine has (``ray.init(num_cpus=128)``), for 8, 32
and 128 virtual workers. As many runs as workers, because a run keeps far fewer
candidates outstanding than its population: most of a generation's time is spent
waiting for its slowest candidate (a crawling gait takes 30 times an infeasible one),
so about 2.3 of its 9 are outstanding on average (measured here at 128 workers with 32
runs: 75 outstanding, the pool busy with all of them); a campaign keeps W workers busy
only with more than W / 2.3 runs.

- **concurrent**: every run at once on one pool (services.campaign.scheduler, what
  ``legbots submit campaign.toml`` does);
- **sequential**: runs one after another on the same pool (what it did before;
  without the Ray start and stop each run paid then), measured on the first
  ``SEQUENTIAL_RUNS`` runs and reported as measured and extrapolated to the campaign
  (× runs / SEQUENTIAL_RUNS: one run at a time makes the makespan a sum over runs).

**The stand-in (used only here).** Evaluations are replaced by sleeps, so that 128
workers fit on 2 cores: the real evaluation is tested elsewhere, and what is measured
here is the scheduling. Each candidate gets a status and a duration drawn from its
memo key (deterministic): infeasible 25 %, ok 60 %, crawling (an ok evaluation whose
robot crawls) 15 %, with the median wall times measured per status in a real campaign
(infeasible 0.13 s, ok 2.76 s, crawling 4.14 s) and a log-normal spread (σ = 0.3; the
mix and the spread are assumptions), all multiplied by a time scale of W / 128 for W
workers, so that the whole benchmark runs in a few minutes: 128 workers get the real
durations, fewer workers proportionally shorter ones. The scale keeps the rate of
evaluations the coordinators must handle (W / (scale × mean evaluation), about 55 per
second) the same at every W: the rate 128 real workers ask for. A uniform scale (×0.01
to ×0.05) would ask the one driver for 1 000 to 5 500 evaluations a second at 128
workers, 20 to 100 times what a real campaign asks, and measure that instead (on this
machine each evaluation costs the driver about 3.5 ms of CPU and 2.2 ms of fsync for its
ledger record). The virtual workers are threads of ``PROCESSES`` Ray
actor processes (``max_concurrency``): 128 processes would not fit in memory; the pool
sees one slot per worker as with real actors.

Reported per worker count: makespan, the ideal (the larger of the work divided by the
workers and the longest run's chain of generation barriers: sum over its generations of
the slowest candidate), utilization (work / (workers × makespan)), and the utilization
while the candidates waiting or running outnumber the workers (target ≥ 0.9 at 128).
The coordinators' overhead per evaluation (the driver's CPU time per evaluation:
scheduling, asking, telling, the ledger's fsynced records and checkpoints) at 128
workers, as a fraction of one unscaled evaluation (target ≤ 1 %) and of one scaled one.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray

from components import corpus
from legbots_core.experiment.binding import bind, strategy_settings
from legbots_core.experiment.parse import parse_experiment
from legbots_core.scores import Status, penalty
from services import actors
from services.actors import EvaluatorPool, Job
from services.campaign.scheduler import PoolShare, RunScheduler
from services.coordinator import Coordinator, Problem
from services.evaluation import EvalRecord, EvalRequest
from tests.benchmarks.common import write
from tests.support import TINY

MEDIAN_S = {"infeasible": 0.13, "ok": 2.76, "crawling": 4.14}
SHARE = {"infeasible": 0.25, "ok": 0.60, "crawling": 0.15}
SPREAD = 0.3
BUDGET = 40
SEQUENTIAL_RUNS = 2
PROCESSES = 4
WORKERS = (8, 32, 128)
MEAN_REAL_S = sum(SHARE[k] * MEDIAN_S[k] * math.exp(SPREAD ** 2 / 2) for k in SHARE)


def stand_in(request: EvalRequest) -> tuple[str, float, float]:
    """(status, unscaled seconds, score) of a request, drawn from its memo key."""
    h = hashlib.sha256(request.memo_key().encode()).digest()
    u, z_u, s_u = (int.from_bytes(h[i:i + 8], "big") / 2**64 for i in (0, 8, 16))
    status = "infeasible" if u < SHARE["infeasible"] else \
        "ok" if u < SHARE["infeasible"] + SHARE["ok"] else "crawling"
    z = float(np.sqrt(2) * _erfinv(2 * z_u - 1))
    return status, MEDIAN_S[status] * math.exp(SPREAD * z), s_u


def _erfinv(y: float) -> float:
    """Inverse error function (Winitzki's approximation, then two Newton steps)."""
    y = min(max(y, -1 + 1e-12), 1 - 1e-12)
    a = 0.147
    ln = math.log(1 - y * y)
    x = math.copysign(math.sqrt(math.sqrt((2 / (math.pi * a) + ln / 2) ** 2 - ln / a)
                                - (2 / (math.pi * a) + ln / 2)), y)
    for _ in range(2):
        x -= (math.erf(x) - y) / (2 / math.sqrt(math.pi) * math.exp(-x * x))
    return x


@ray.remote(num_cpus=0)
class SleepEvaluator:
    """Threads that sleep for the stand-in's duration × ``scale`` (see the module
    docstring)."""

    def __init__(self, scale: float) -> None:
        self.scale = scale

    def pid(self) -> int:
        return os.getpid()

    def evaluate(self, request: EvalRequest, run: str | None = None,
                 stream: bool = True) -> EvalRecord:
        status, seconds, u = stand_in(request)
        t0 = time.monotonic()
        time.sleep(seconds * self.scale)
        t1 = time.monotonic()
        st = Status.INFEASIBLE if status == "infeasible" else Status.OK
        if st is Status.INFEASIBLE:
            score = penalty(st, depth_mm=10 * u)
        else:
            score = u + (1.0 if status == "crawling" else 0.0)
        return EvalRecord(request.candidate_id, score, st, {}, {
            "total_s": t1 - t0, "start_s": t0, "end_s": t1}, None, request.seed, "bench",
            request.memo_key())

    def close(self) -> None:
        pass


class StandInPool(EvaluatorPool):
    """The evaluator pool over ``workers`` threads of a few sleeping processes."""

    def __init__(self, workers: int, scale: float) -> None:
        per = math.ceil(workers / PROCESSES)
        remote: Any = SleepEvaluator
        self._procs = [remote.options(max_concurrency=2 * per + 2).remote(scale)
                       for _ in range(PROCESSES)]
        ray.get([p.pid.remote() for p in self._procs])
        super().__init__("bench-scale", workers, recycle_after=10**9, shared=True)

    def _spawn(self, k: int) -> Any:
        return self._procs[k % PROCESSES]

    def close(self) -> None:
        for p in self._procs:
            ray.kill(p, no_restart=True)


class TimedScheduler(RunScheduler):
    """The scheduler, noting when each job was queued and answered (monotonic s)."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.queued: dict[tuple[str, str], float] = {}
        self.answered: dict[tuple[str, str], float] = {}
        self.records: dict[tuple[str, str], EvalRecord] = {}

    def _advance(self, c: Coordinator) -> None:
        before = len(self.queues[c.run_id])
        super()._advance(c)
        now = time.monotonic()
        for job in list(self.queues[c.run_id])[before:]:
            self.queued.setdefault(job.key, now)

    def done(self, job: Job, rec: EvalRecord) -> None:
        self.answered[job.key] = time.monotonic()
        self.records[job.key] = rec
        super().done(job, rec)


def coordinators(root: Path, seeds: list[int]) -> list[Coordinator]:
    out = []
    spec = corpus.load("r01")
    for seed in seeds:
        exp = parse_experiment(TINY.replace("seed = 5", f"seed = {seed}").replace(
            "max_evaluations = 15", f"max_evaluations = {BUDGET}"))
        space = bind(exp, spec, 4)
        rid = f"scale-s{seed}"
        out.append(Coordinator(rid, Problem("r01", space, exp.task.name, exp.task.duration_s,
                                            {}, exp.seed), strategy_settings(exp, space),
                               PoolShare(lambda score, run: None, rid), root))
    return out


def drive(pool: StandInPool, coords: list[Coordinator]) -> dict[str, Any]:
    """Run the coordinators together on ``pool``; timings of every job."""
    sched = TimedScheduler(coords)
    cpu0, t0 = time.process_time(), time.monotonic()
    sched.start()
    pool.serve(sched)
    sched.close(True)
    return {"cpu_s": time.process_time() - cpu0, "wall_s": time.monotonic() - t0,
            "t0": t0, "queued": sched.queued, "answered": sched.answered,
            "records": sched.records}


def saturated_utilization(spans: list[dict[str, Any]], workers: int) -> float | None:
    """Busy worker time / (workers × time) over the times when the candidates queued or
    running (asked, not answered) outnumber the workers."""
    events: list[tuple[float, int, int]] = []  # (t, Δoutstanding, Δbusy)
    for s in spans:
        for key, q in s["queued"].items():
            rec = s["records"][key]
            events += [(q, 1, 0), (s["answered"][key], -1, 0),
                       (rec.timings_s["start_s"], 0, 1), (rec.timings_s["end_s"], 0, -1)]
    events.sort()
    outstanding = busy = 0
    covered = busy_time = 0.0
    last = events[0][0]
    for t, d_out, d_busy in events:
        if outstanding > workers:
            covered += t - last
            busy_time += busy * (t - last)
        outstanding += d_out
        busy += d_busy
        last = t
    return busy_time / (workers * covered) if covered > 0 else None


def measure(workers: int, concurrent: bool) -> dict[str, Any]:
    scale = workers / 128
    with tempfile.TemporaryDirectory() as tmp:
        pool = StandInPool(workers, scale)
        try:
            seeds = list(range(1, (workers if concurrent else SEQUENTIAL_RUNS) + 1))
            groups = [seeds] if concurrent else [[s] for s in seeds]
            t0 = time.monotonic()
            spans = [drive(pool, coordinators(Path(tmp), g)) for g in groups]
            makespan = time.monotonic() - t0
        finally:
            pool.close()
    recs = [r for s in spans for r in s["records"].values()]
    work = sum(r.timings_s["total_s"] for r in recs)
    chains: list[float] = []
    for s in spans:  # each run's chain of generation barriers
        by_gen: dict[tuple[str, str], float] = {}
        for (rid, cid), r in s["records"].items():
            g = (rid, cid.split(".")[2])
            by_gen[g] = max(by_gen.get(g, 0.0), r.timings_s["total_s"])
        per_run: dict[str, float] = {}
        for (rid, _), d in by_gen.items():
            per_run[rid] = per_run.get(rid, 0.0) + d
        chains += per_run.values()
    ideal = max(work / workers, max(chains)) if concurrent else \
        sum(max(work_g / workers, chain) for work_g, chain in zip(
            [sum(r.timings_s["total_s"] for r in s["records"].values()) for s in spans],
            chains, strict=True))
    cpu = sum(s["cpu_s"] for s in spans)
    runs = workers if concurrent else len(spans)
    return {"workers": workers, "mode": "concurrent" if concurrent else "sequential",
            "time_scale": scale, "runs": runs, "evaluations": len(recs),
            "makespan_s": makespan, "ideal_s": ideal,
            "campaign_makespan_s": makespan * workers / runs,
            "makespan_vs_ideal": makespan / ideal, "utilization": work / (workers * makespan),
            "saturated_utilization": saturated_utilization(spans, workers),
            "driver_cpu_per_evaluation_ms": 1e3 * cpu / len(recs),
            "overhead_vs_real_evaluation": cpu / len(recs) / MEAN_REAL_S,
            "overhead_vs_scaled_evaluation": cpu / len(recs) / (MEAN_REAL_S * scale)}


def main(out: Path) -> None:
    rt = actors.connect(num_cpus=max(WORKERS), dashboard=False)
    rows = []
    try:
        for workers in WORKERS:
            for concurrent in (True, False):
                row = measure(workers, concurrent)
                rows.append(row)
                sat = row["saturated_utilization"]
                print(f"{workers:4d} workers {row['mode']:10s} (time ×{row['time_scale']:.4g}, "
                      f"{row['runs']} runs): {row['evaluations']} "
                      f"evaluations, makespan {row['makespan_s']:.1f} s (campaign "
                      f"{row['campaign_makespan_s']:.1f} s; ideal "
                      f"{row['ideal_s']:.1f} s, ×{row['makespan_vs_ideal']:.2f}), "
                      f"utilization {row['utilization']:.2f}, while candidates outnumber "
                      f"workers {'—' if sat is None else f'{sat:.2f}'}, driver "
                      f"{row['driver_cpu_per_evaluation_ms']:.2f} ms CPU/evaluation "
                      f"({100 * row['overhead_vs_real_evaluation']:.3f} % of a real one, "
                      f"{100 * row['overhead_vs_scaled_evaluation']:.2f} % of a scaled one)",
                      flush=True)
    finally:
        actors.shutdown(rt)
    path = write(out, "scale", {"runs": "as many as workers", "budget": BUDGET,
                                "mean_real_evaluation_s": MEAN_REAL_S, "rows": rows})
    print(f"written {path}")


if __name__ == "__main__":
    main(Path("bench-results"))
