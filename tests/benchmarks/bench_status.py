"""The cost of hopeless candidates: wall time per evaluation by status on a real run.

Issue [sim-speed] (2): a small campaign through the real service (embedded Ray,
:func:`services.campaign.execute.submit_local`, 2 workers, no streaming): r01 (the quick
start's robot, cheap) and r09 (a robot whose candidates are dear) learn to walk for
CMA-ES's first two generations, sampled over the whole box, where the statuses turn up:
ok, crawling (ok with C >= 1 N·s, :func:`services.analysis.timing.status_of`), unstable,
infeasible. It prints, by status, the count, the median and p90 of the worker's wall time
per evaluation (``worker_s``) and the status's share of the total worker time; then the
same by robot, and the dearest evaluations (robot, candidate, C, x, seconds).

What makes them dear (cProfile of the dearest, an r01 crawler, C = 9.8 N·s, and of an
r09 one, C = 92 N·s): Bullet's ``stepSimulation``, 89 % and 77 % of the evaluation;
the per-step contact read 4 % and 3 %, the servo, joint reads and IK the rest. A
crawling body's many contacts make each step dearer (8 contact points per step
against 4 for r01's walking default, 0.87 ms against 0.64 ms per step).

Why no evaluation is cut short (an exact early exit): the strategy is pycma's with
``CMA_active`` (its default): the worst candidates of a generation get negative
recombination weights, so the rank of every candidate, the hopeless ones included,
moves the covariance; and the values themselves (not only their order) reach pycma's
``tolfun``/``tolfunhist`` stops, the flat-generation test (best against the
⌈0.7 λ⌉-th), the ledger and the analysis. An early stop must therefore give the very
score the full episode gives. None of a walk score's terms is settled before the end:
x goes either way, C and E only grow but enter as (1 + C⁴)·E/(T·x) with the final x,
and :func:`legbots_core.scores.bounded` is strictly increasing (it never saturates
for finite values). Unstable runs already stop when they blow up and infeasible ones
before the first step. What is left is cheaper computation of the same numbers: the
contact read and the step loop around Bullet (moved to C on the step-loop branch),
and Bullet's step itself, which is the physics and stays as it is.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

from legbots_core.experiment.campaign import parse_runs
from services.analysis import timing
from services.campaign.execute import submit_local
from services.campaign.prepare import Options, SilentReporter
from tests.benchmarks.common import write

ROBOTS = ("r01", "r09")
EVALUATIONS = 26
"""Per robot: 2 generations of 13 (d = 16 for both: λ = 12 and the re-injected x0)."""
CAMPAIGN = f"""
[campaign]
name = "hopeless"
robots = {json.dumps(list(ROBOTS))}
tasks = ["walk"]

[experiment]
seed = 3

[optimizer]
restarts = 0

[budget]
max_evaluations = {EVALUATIONS}

[workers]
count = 2

[streaming]
enabled = false
"""


def run_campaign(store: Path) -> tuple[list[dict[str, Any]], float]:
    """Every evaluation record of the campaign (``robot`` added) and its wall time, s."""
    runs = parse_runs(CAMPAIGN, "hopeless.toml")
    t = time.perf_counter()
    outcomes = submit_local(runs, Options(store=str(store), workers=2, dashboard=False),
                            SilentReporter())
    wall = time.perf_counter() - t
    evals = []
    for o, run in zip(outcomes, runs, strict=True):
        for line in (Path(o.run_dir) / "ledger.jsonl").read_text().splitlines():
            r = json.loads(line)
            if r.get("type") == "evaluation":
                evals.append({**r, "robot": run.experiment.robot.ref})
    return evals, wall


def table(title: str, rows: dict[str, Any]) -> None:
    """Print one status table."""
    print(f"{title:<14} {'count':>5} {'median s':>9} {'p90 s':>8} {'total s':>8} {'share':>7}")
    for s, v in rows.items():
        print(f"{s:<14} {v['count']:5d} {v['median_s']:9.2f} {v['p90_s']:8.2f} "
              f"{v['total_s']:8.1f} {v['share']:7.1%}")


def main(out_dir: Path) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        evals, wall = run_campaign(Path(tmp) / "store")
    overall = timing.by_status(evals)
    by_robot = {r: timing.by_status([e for e in evals if e["robot"] == r]) for r in ROBOTS}
    print(f"{len(evals)} evaluations of {', '.join(ROBOTS)} in {wall:.1f} s on 2 workers "
          f"(walk, {EVALUATIONS} each); worker wall time per evaluation by status:")
    table("status", overall)
    for r, rows in by_robot.items():
        table(r, rows)
    dear = sorted(evals, key=lambda e: -float(e["timings_s"].get("worker_s", 0.0)))[:8]
    print("dearest: " + "; ".join(
        f"{e['robot']} {e['candidate_id'][-8:]} {timing.status_of(e)} "
        f"C={e['terms'].get('impulse_ns', float('nan')):.3g} N·s "
        f"x={e['terms'].get('x_mm', float('nan')):.0f} mm "
        f"{e['timings_s'].get('worker_s', 0.0):.1f} s" for e in dear))
    figures = {"wall_s": wall, "evaluations": len(evals), "by_status": overall,
               "by_robot": by_robot,
               "dearest": [{"robot": e["robot"], "candidate_id": e["candidate_id"],
                            "status": timing.status_of(e), "terms": e["terms"],
                            "timings_s": e["timings_s"], "params": e["params"]}
                           for e in dear]}
    write(out_dir, "status", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
