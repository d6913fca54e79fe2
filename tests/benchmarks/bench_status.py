"""The cost of hopeless candidates: wall time per evaluation by status on a real run.

Issue [sim-speed] (2): a small campaign through the real service (embedded Ray,
:func:`services.campaign.execute.submit_local`, 2 workers, no streaming): r01 (the quick
start's robot, cheap) and r09 (a robot whose candidates are dear) learn to walk for
CMA-ES's first two generations, sampled over the whole box, where the statuses turn up:
ok, crawling (ok with C >= 1 N·s, :func:`tests.benchmarks.timeline.status_of`), unstable,
infeasible. It prints, by status, the count, the median and p90 of the worker's wall time
per evaluation (``worker_s``) and the status's share of the total worker time; then the
same by robot, and the dearest evaluations (robot, candidate, C, x, seconds).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

from legbots_core.experiment.campaign import parse_runs
from services.campaign.execute import submit_local
from services.campaign.prepare import Options, SilentReporter
from tests.benchmarks import timeline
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
    overall = timeline.by_status(evals)
    by_robot = {r: timeline.by_status([e for e in evals if e["robot"] == r]) for r in ROBOTS}
    print(f"{len(evals)} evaluations of {', '.join(ROBOTS)} in {wall:.1f} s on 2 workers "
          f"(walk, {EVALUATIONS} each); worker wall time per evaluation by status:")
    table("status", overall)
    for r, rows in by_robot.items():
        table(r, rows)
    dear = sorted(evals, key=lambda e: -float(e["timings_s"].get("worker_s", 0.0)))[:8]
    print("dearest: " + "; ".join(
        f"{e['robot']} {e['candidate_id'][-8:]} {timeline.status_of(e)} "
        f"C={e['terms'].get('impulse_ns', float('nan')):.3g} N·s "
        f"x={e['terms'].get('x_mm', float('nan')):.0f} mm "
        f"{e['timings_s'].get('worker_s', 0.0):.1f} s" for e in dear))
    figures = {"wall_s": wall, "evaluations": len(evals), "by_status": overall,
               "by_robot": by_robot,
               "dearest": [{"robot": e["robot"], "candidate_id": e["candidate_id"],
                            "status": timeline.status_of(e), "terms": e["terms"],
                            "timings_s": e["timings_s"], "params": e["params"]}
                           for e in dear]}
    write(out_dir, "status", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
