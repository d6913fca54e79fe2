"""The optimizers on real evaluations of r01, at equal budget (issue [optimizers]).

Every run evaluates through the one evaluation path (``services.evaluation.evaluate_request``,
PyBullet, the robot compiled into a scratch store) in this process, as a worker would, and
tells the strategy what the coordinator tells it (``Problem.told``); no Ray, no ledger.

- ``walk`` (score ``distance``) and ``walk-energy`` (score ``distance-energy``): BIPOP, TPE,
  Optuna's CMA-ES and random search; the figure is the best distance walked (x of the best
  score's evaluation, mm) and the best score;
- ``walk`` with ``objectives = ["distance", "energy"]``: NSGA-II, TPE and random search; the
  figure is the hypervolume of the evaluations' front (minimized −x in mm and E in N·m·s)
  against the fixed reference point (0 mm, :data:`REFERENCE_ENERGY_NMS`), mm·N·m·s.

Real evaluations are expensive here (a shared 2-core machine; an r01 evaluation of 1 s took
2–10 s at a load average of 15–29, compiling the new morphology and simulating), so the
budgets are small: :data:`BUDGET` evaluations per run, generations of :data:`POPSIZE`, 1 s
walks, every robot and gait parameter searched from the defaults (d = 16), :data:`SEEDS`
seeds, medians. At
this budget the comparison says which optimizer makes the most of a few generations, not
which converges best; two processes run the runs side by side.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from legbots_core.experiment.binding import strategy_settings
from legbots_core.experiment.campaign import parse_runs
from legbots_core.experiment.model import simulation_dict
from legbots_core.objectives import hypervolume_2d, pareto_front
from legbots_core.strategy.registry import new_strategy
from services.campaign.checks import check_run
from services.coordinator import Problem
from services.evaluation import WorkerContext, evaluate_request
from tests.benchmarks.common import write

BUDGET = 30
POPSIZE = 6
DURATION_S = 1.0
SEEDS = (1, 2, 3)
REFERENCE_ENERGY_NMS = 1.0
"""The hypervolume's reference energy: about twice what r01's default robot spends in a 1 s
walk (0.45–0.55 N·m·s); with x = 0 mm, the reference point is "standing still, at twice
the default's energy"."""

SINGLE = ("bipop", "tpe", "optuna-cmaes", "random")
MULTI = ("nsga2", "tpe", "random")
ROOT = Path(__file__).resolve().parents[2]


def experiment(task: str, optimizer: str, seed: int, two: bool) -> str:
    """The experiment text of one run."""
    objectives = 'objectives = ["distance", "energy"]\n' if two else ""
    return f"""
[experiment]
name = "bench-{task}-{optimizer}-{seed}{'-two' if two else ''}"
seed = {seed}
[robot]
id = "r01"
[task]
name = "{task}"
duration_s = {DURATION_S}
{objectives}
[simulation]
backlash = true
friction = 0.5
[optimizer]
name = "{optimizer}"
popsize = {POPSIZE}
restarts = 3
[budget]
max_evaluations = {BUDGET}
"""


def one_run(task: str, optimizer: str, seed: int, two: bool) -> dict[str, Any]:
    """One run to its budget; every evaluation's figures."""
    (run,) = parse_runs(experiment(task, optimizer, seed, two), "bench.toml")
    exp = run.experiment
    space, _ = check_run(run, {})
    problem = Problem(exp.robot.ref, space, exp.task.name, exp.task.duration_s,
                      simulation_dict(exp.simulation), exp.seed, exp.task.objectives)
    strategy = new_strategy(strategy_settings(exp, space))
    evals: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as store:
        ctx = WorkerContext(store)
        while not strategy.finished:
            told = {}
            for c in strategy.ask():
                rec = evaluate_request(problem.request(c), ctx)
                told[c.id] = problem.told(rec)
                evals.append({"id": c.id, "score": rec.told, "status": rec.status.value,
                              "told": told[c.id],
                              "x_mm": rec.terms.get("x_mm"),
                              "energy_nms": rec.terms.get("energy_nms")})
            strategy.tell(told)
    best = min(evals, key=lambda e: e["score"])
    out: dict[str, Any] = {"task": task, "optimizer": optimizer, "seed": seed, "two": two,
                           "evaluations": len(evals), "wall_s": time.perf_counter() - t0,
                           "best_score": best["score"], "best_distance_mm": best["x_mm"],
                           "max_distance_mm": max((e["x_mm"] for e in evals
                                                   if e["status"] == "ok"), default=None),
                           "evals": evals}
    if two:
        pts = [tuple(e["told"]) for e in evals]  # (−distance, energy), as the strategy was told
        out["front"] = [pts[i] for i in pareto_front(pts)]
        out["hypervolume"] = hypervolume_2d(pts, (0.0, REFERENCE_ENERGY_NMS))
    return out


def _one(args: tuple[str, str, int, bool]) -> dict[str, Any]:
    r = one_run(*args)
    print(f"  {r['task']:11} {'two ' if r['two'] else ''}{r['optimizer']:12} seed {r['seed']}: "
          f"best x {r['best_distance_mm']:.0f} mm, score {r['best_score']:.4g}"
          + (f", hypervolume {r['hypervolume']:.1f}" if r["two"] else "")
          + f" ({r['wall_s']:.0f} s)", flush=True)
    return r


def _median(rows: list[dict[str, Any]], key: str) -> float:
    return statistics.median(float(r[key]) for r in rows)


def main(out_dir: Path, workers: int = 2) -> dict[str, Any]:
    jobs = [(task, opt, seed, False) for task in ("walk", "walk-energy") for opt in SINGLE
            for seed in SEEDS] + [("walk", opt, seed, True) for opt in MULTI for seed in SEEDS]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers) as pool:
        runs = list(pool.map(_one, jobs))
    print(f"{len(runs)} runs, {sum(r['evaluations'] for r in runs)} evaluations, "
          f"{time.perf_counter() - t0:.0f} s wall ({workers} processes)")
    table = []
    print(f"\nmedians over seeds {list(SEEDS)}; {BUDGET} evaluations per run, λ = {POPSIZE}, "
          f"{DURATION_S:g} s walks, r01 with every parameter searched (d = 16)")
    print(f"{'task':12} {'optimizer':13} {'best x (mm)':>12} {'best score':>11} "
          f"{'max x (mm)':>11} {'hypervolume':>12}")
    for task, two, opts in (("walk", False, SINGLE), ("walk-energy", False, SINGLE),
                            ("walk", True, MULTI)):
        for opt in opts:
            rows = [r for r in runs if (r["task"], r["two"], r["optimizer"]) == (task, two, opt)]
            row = {"task": task + (" (distance, energy)" if two else ""), "optimizer": opt,
                   "best_distance_mm": _median(rows, "best_distance_mm"),
                   "best_score": _median(rows, "best_score"),
                   "max_distance_mm": _median(rows, "max_distance_mm"),
                   "hypervolume": _median(rows, "hypervolume") if two else None,
                   "per_seed_best_distance_mm": [r["best_distance_mm"] for r in rows],
                   "per_seed_hypervolume": [r.get("hypervolume") for r in rows]}
            table.append(row)
            hv = f"{row['hypervolume']:12.1f}" if two else f"{'':>12}"
            label = "walk (2 obj.)" if two else task
            print(f"{label:12} {opt:13} {row['best_distance_mm']:12.0f} "
                  f"{row['best_score']:11.4g} {row['max_distance_mm']:11.0f} {hv}")
    figures = {"budget": BUDGET, "popsize": POPSIZE, "duration_s": DURATION_S,
               "seeds": list(SEEDS), "reference_point": [0.0, REFERENCE_ENERGY_NMS],
               "table": table, "runs": runs}
    write(out_dir, "optimizers", figures)
    return figures


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("bench-results"))
