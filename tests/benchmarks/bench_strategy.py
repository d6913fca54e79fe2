"""The BIPOP CMA-ES strategy: ask+tell overhead per evaluation and quality against pycma.

Issue 6: the coordinator overhead per evaluation must stay ≤ 1 % of an evaluation (a
few seconds of simulation), so the strategy's own share is measured here on a free
objective, at the paper's dimensions (15–20) and populations (pycma's default, 48),
with the checkpoint size and time. Then our BIPOP against pycma's own
``cma.fmin2(..., bipop=True)`` on 6-D Rastrigin and 10-D Rosenbrock in [0, 1] with the
same budget, x0, σ0 and restarts, over several seeds.

The overhead is measured twice, in child processes: with OpenBLAS's default threads and
with ``OPENBLAS_NUM_THREADS=1``. On this shared 2-core machine pycma's per-generation
``eigh`` of the d×d covariance is about 20× slower with threads under load (5.6 ms
against 0.28 ms at d = 40), so the coordinator should run with one BLAS thread.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from legbots_core.strategy import Strategy
from legbots_core.strategy_reference import rastrigin01, rosenbrock01, run_ours, run_pycma
from legbots_core.strategy_settings import StrategySettings
from tests.benchmarks.common import write


def sphere(x: tuple[float, ...]) -> float:
    return float(sum((v - 0.3) ** 2 for v in x))


def overhead(dimension: int, popsize: int | None, evaluations: int) -> dict[str, Any]:
    """Wall time of ask + tell per evaluation (objective excluded), and checkpoint cost."""
    s = Strategy(StrategySettings(dimension=dimension, sigma0=0.2, seed=3, restarts=9,
                                  popsize=popsize, max_evaluations=evaluations))
    strategy_s, blobs, ckpt_s = 0.0, [], 0.0
    while not s.finished:
        t = time.perf_counter()
        cands = s.ask()
        strategy_s += time.perf_counter() - t
        values = {c.id: sphere(c.x) for c in cands}
        t = time.perf_counter()
        s.tell(values)
        strategy_s += time.perf_counter() - t
        t = time.perf_counter()
        blobs.append(len(s.checkpoint()))
        ckpt_s += time.perf_counter() - t
    n = s.status.evaluations
    return {"dimension": dimension, "popsize": s.settings.resolved_popsize if popsize is None
            else popsize, "evaluations": n, "generations": len(blobs),
            "ask_tell_us_per_eval": 1e6 * strategy_s / n,
            "checkpoint_ms_per_generation": 1e3 * ckpt_s / len(blobs),
            "checkpoint_kb": statistics.median(blobs) / 1024}


def overhead_in_child(dimension: int, popsize: int | None, evaluations: int,
                      blas_threads: int | None) -> dict[str, Any]:
    """:func:`overhead` in a fresh interpreter, with OPENBLAS_NUM_THREADS set or not."""
    env = dict(os.environ)
    env.pop("OPENBLAS_NUM_THREADS", None)
    if blas_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = str(blas_threads)
    code = ("import json; from tests.benchmarks.bench_strategy import overhead; "
            f"print(json.dumps(overhead({dimension}, {popsize}, {evaluations})))")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, check=True,
                         capture_output=True, text=True).stdout
    row: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    row["blas_threads"] = "default" if blas_threads is None else blas_threads
    return row


def compare(name: str, f: Any, d: int, budget: int, seeds: range) -> dict[str, Any]:
    ours, theirs = [], []
    for seed in seeds:
        x0 = tuple(float(v) for v in np.random.default_rng(100 + seed).random(d))
        ours.append(run_ours(f, StrategySettings(dimension=d, x0=x0, sigma0=0.25, seed=seed,
                                                 restarts=9, max_evaluations=budget)))
        theirs.append(run_pycma(f, x0, 0.25, seed=seed, restarts=9, max_evaluations=budget))
    return {"function": name, "dimension": d, "budget": budget, "seeds": len(seeds),
            "ours_median": statistics.median(o.best_f for o in ours),
            "pycma_median": statistics.median(o.best_f for o in theirs),
            "ours_best": [o.best_f for o in ours], "pycma_best": [o.best_f for o in theirs],
            "ours_runs": [o.runs for o in ours], "pycma_runs": [o.runs for o in theirs],
            "ours_evals": [o.evaluations for o in ours],
            "pycma_evals": [o.evaluations for o in theirs]}


def main(out_dir: Path) -> dict[str, Any]:
    rows = [overhead_in_child(d, lam, 20000, threads) for threads in (None, 1)
            for d, lam in ((18, None), (18, 48), (40, None))]
    print(f"{'BLAS':>7} {'d':>3} {'λ':>4} {'evals':>6} {'ask+tell µs/eval':>17} "
          f"{'ckpt ms/gen':>12} {'ckpt KiB':>9}")
    for r in rows:
        print(f"{r['blas_threads']!s:>7} {r['dimension']:3d} {r['popsize']:4d} "
              f"{r['evaluations']:6d} {r['ask_tell_us_per_eval']:17.1f} "
              f"{r['checkpoint_ms_per_generation']:12.2f} {r['checkpoint_kb']:9.1f}")
    table = [compare("rastrigin", rastrigin01, 6, 20000, range(1, 12)),
             compare("rosenbrock", rosenbrock01, 10, 20000, range(1, 12))]
    print(f"{'function':11} {'d':>3} {'budget':>7} {'seeds':>5} {'ours median':>12} "
          f"{'pycma median':>13}")
    for t in table:
        print(f"{t['function']:11} {t['dimension']:3d} {t['budget']:7d} {t['seeds']:5d} "
              f"{t['ours_median']:12.4g} {t['pycma_median']:13.4g}")
        print("  ours  " + " ".join(f"{v:.3g}" for v in t["ours_best"]))
        print("  pycma " + " ".join(f"{v:.3g}" for v in t["pycma_best"]))
    figures = {"overhead": rows, "comparison": table}
    write(out_dir, "strategy", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
