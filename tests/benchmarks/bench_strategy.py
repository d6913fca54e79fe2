"""The BIPOP CMA-ES strategy: ask+tell overhead per evaluation and quality against pycma.

Issue 6: the coordinator overhead per evaluation must stay ≤ 1 % of an evaluation (a
few seconds of simulation), so the strategy's own share is measured here on a free
objective, at the paper's dimensions (15–20) and populations (pycma's default, 48),
with the checkpoint size and time.

Then our BIPOP against pycma's own ``cma.fmin2(..., bipop=True)`` at the paper's
settings (paper §4: 3 restarts, initial elitism, tolfun 1e-6, tolx 1e-3, σ0 = 1/d) with
3000 evaluations at d = 16 in [0, 1]^16, on sphere, ellipsoid (condition 1e6),
Rosenbrock, Rastrigin and a flat plateau (a constant penalty on x_0 < 1/3, the start
inside it, a sphere elsewhere: what a robot that falls from its first gaits looks like to
the strategy); same x0 (uniform random per seed, x_0 scaled into the plateau for it), σ0,
popsize, tolerances and budget; medians over 15 seeds. The target, our median ≤ fmin2's,
is judged against fmin2 on common random numbers ("paired": each of its runs samples
from the generator our run of the same index uses), since with independent streams two
equal algorithms differ by sampling luck alone; the independent fmin2 is shown beside.
pycma's best counts only its first 3000 evaluations (it passes ``maxfevals`` by up to a
generation, then evaluates the final mean); ours never passes the budget. Then the
same at 9 restarts and 2500 evaluations, where pycma's restarts on the plateau all end
after one generation.

Then the other optimizers at equal budget (issue [optimizers]): BIPOP against Optuna's TPE,
Optuna's CMA-ES (BIPOP restarts) and uniform random search, all from the same x0 and
population, on the same functions at d = 6 with 150 evaluations, medians over 3 seeds
(:func:`optimizers`; multivariate TPE's cost grows with the trials told, 200 s for one run
of 400 evaluations at d = 8 on this loaded machine, so this budget is far smaller than the
pycma comparison's; ``python -m tests.benchmarks.bench_strategy optimizers`` runs it
alone).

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

from legbots_core.strategy.cmaes import Strategy
from legbots_core.strategy.reference import (
    PLATEAU_EDGE,
    PLATEAU_VALUE,
    Objective,
    ellipsoid01,
    plateau01,
    rastrigin01,
    rosenbrock01,
    run_ours,
    run_pycma,
    sphere01,
)
from legbots_core.strategy.registry import new_strategy
from legbots_core.strategy.settings import StrategySettings
from tests.benchmarks.common import write

DIMENSION = 16
SEEDS = range(1, 16)
FUNCTIONS: dict[str, Objective] = {"sphere": sphere01, "ellipsoid": ellipsoid01,
                                   "rosenbrock": rosenbrock01, "rastrigin": rastrigin01,
                                   "plateau": plateau01}


def overhead(dimension: int, popsize: int | None, evaluations: int) -> dict[str, Any]:
    """Wall time of ask + tell per evaluation (objective excluded), and checkpoint cost."""
    s = Strategy(StrategySettings(dimension=dimension, sigma0=0.2, seed=3, restarts=9,
                                  popsize=popsize, max_evaluations=evaluations))
    strategy_s, blobs, ckpt_s = 0.0, [], 0.0
    while not s.finished:
        t = time.perf_counter()
        cands = s.ask()
        strategy_s += time.perf_counter() - t
        values = {c.id: sphere01(c.x) for c in cands}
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


def start(name: str, seed: int, d: int) -> tuple[float, ...]:
    """The x0 of a seed: uniform in [0, 1]^d; for the plateau, x_0 scaled into it."""
    x0 = np.random.default_rng(100 + seed).random(d)
    if name == "plateau":
        x0[0] *= PLATEAU_EDGE
    return tuple(float(v) for v in x0)


def compare(name: str, d: int, budget: int, restarts: int, seeds: range) -> dict[str, Any]:
    """Ours and fmin2 at the paper's settings (σ0 = 1/d, default λ, tolerances) per seed."""
    f = FUNCTIONS[name]
    ours, theirs, paired = [], [], []
    for seed in seeds:
        x0 = start(name, seed, d)
        ours.append(run_ours(f, StrategySettings(dimension=d, x0=x0, seed=seed,
                                                 restarts=restarts, max_evaluations=budget)))
        for out, same_samples in ((theirs, False), (paired, True)):
            out.append(run_pycma(f, x0, 1.0 / d, seed=seed, restarts=restarts,
                                 max_evaluations=budget, paired=same_samples))
    ours_best = [o.best_f for o in ours]
    row: dict[str, Any] = {"function": name, "dimension": d, "budget": budget,
                           "restarts": restarts, "seeds": len(seeds),
                           "ours_median": statistics.median(ours_best),
                           "ours_stuck": sum(v >= PLATEAU_VALUE for v in ours_best),
                           "ours_best": ours_best, "ours_runs": [o.runs for o in ours],
                           "ours_evals": [o.evaluations for o in ours]}
    for key, outs in (("pycma", theirs), ("paired", paired)):
        best = [o.best_f for o in outs]
        row.update({f"{key}_median": statistics.median(best),
                    f"{key}_ours_wins": sum(a <= b for a, b in zip(ours_best, best,
                                                                   strict=True)),
                    f"{key}_stuck": sum(v >= PLATEAU_VALUE for v in best),
                    f"{key}_best": best, f"{key}_best_all_evaluations":
                        [o.best_f_all for o in outs],
                    f"{key}_runs": [o.runs for o in outs],
                    f"{key}_evals": [o.evaluations for o in outs]})
    # The target (issue [corpus-walks]): median best ≤ fmin2's at the same budget. Judged
    # on common random numbers: with independent streams two equal algorithms differ by
    # sampling luck alone (15 seeds: their medians scatter by about 1.5x on the sphere).
    row["target_met"] = row["ours_median"] <= row["paired_median"]
    return row


def print_table(table: list[dict[str, Any]]) -> None:
    print("medians of the best f; pycma = fmin2 seeded by its own seed, paired = fmin2 "
          "sampling each run from our run's generator;\n'≤' = seeds where ours ≤ it; "
          "stuck = seeds still on the plateau's penalty (ours/pycma/paired);\n"
          "target = ours' median ≤ paired fmin2's (same budget, same random numbers)")
    print(f"{'function':11} {'d':>3} {'budget':>6} {'restarts':>8} {'seeds':>5} "
          f"{'ours':>10} {'pycma':>10} {'≤':>3} {'paired':>10} {'≤':>3} {'stuck':>8}")
    for t in table:
        print(f"{t['function']:11} {t['dimension']:3d} {t['budget']:6d} {t['restarts']:8d} "
              f"{t['seeds']:5d} {t['ours_median']:10.4g} {t['pycma_median']:10.4g} "
              f"{t['pycma_ours_wins']:3d} {t['paired_median']:10.4g} "
              f"{t['paired_ours_wins']:3d} "
              f"{t['ours_stuck']:>2d}/{t['pycma_stuck']}/{t['paired_stuck']:<3} "
              f"{'met' if t['target_met'] else 'missed':>6}")
        for key in ("ours", "pycma", "paired"):
            print(f"  {key:6} " + " ".join(f"{v:.3g}" for v in t[f"{key}_best"]))


OPTIMIZERS = ("bipop", "tpe", "optuna-cmaes", "random")


def best_of(name: str, f: Objective, settings: StrategySettings) -> tuple[float, float]:
    """(best f, wall s) of one optimizer run to its budget."""
    s = new_strategy(settings)
    t = time.perf_counter()
    best = float("inf")
    while not s.finished:
        cands = s.ask()
        values = {c.id: f(c.x) for c in cands}
        best = min(best, *values.values())
        s.tell(values)
    return best, time.perf_counter() - t


def optimizers(d: int = 6, budget: int = 150, seeds: range = range(1, 4)
               ) -> list[dict[str, Any]]:
    """Median best f of each optimizer per function, same x0, λ, σ0 and budget."""
    rows = []
    for fname, f in FUNCTIONS.items():
        row: dict[str, Any] = {"function": fname, "dimension": d, "budget": budget,
                               "seeds": len(seeds)}
        for name in OPTIMIZERS:
            got = [best_of(name, f, StrategySettings(
                dimension=d, x0=start(fname, seed, d), seed=seed, restarts=3,
                max_evaluations=budget, name=name)) for seed in seeds]
            row[name] = statistics.median(b for b, _ in got)
            row[f"{name}_best"] = [b for b, _ in got]
            row[f"{name}_s_per_run"] = statistics.median(t for _, t in got)
        rows.append(row)
    print(f"medians of the best f at d = {d}, {budget} evaluations, {len(seeds)} seeds "
          "(same x0, λ, σ0); wall s per run in brackets")
    print(f"{'function':11} " + " ".join(f"{n:>20}" for n in OPTIMIZERS))
    for r in rows:
        print(f"{r['function']:11} " + " ".join(
            f"{r[n]:12.4g} ({r[n + '_s_per_run']:4.1f} s)" for n in OPTIMIZERS))
    return rows


def main(out_dir: Path) -> dict[str, Any]:
    rows = [overhead_in_child(d, lam, 20000, threads) for threads in (None, 1)
            for d, lam in ((18, None), (18, 48), (40, None))]
    print(f"{'BLAS':>7} {'d':>3} {'λ':>4} {'evals':>6} {'ask+tell µs/eval':>17} "
          f"{'ckpt ms/gen':>12} {'ckpt KiB':>9}")
    for r in rows:
        print(f"{r['blas_threads']!s:>7} {r['dimension']:3d} {r['popsize']:4d} "
              f"{r['evaluations']:6d} {r['ask_tell_us_per_eval']:17.1f} "
              f"{r['checkpoint_ms_per_generation']:12.2f} {r['checkpoint_kb']:9.1f}")
    table = [compare(name, DIMENSION, 3000, 3, SEEDS) for name in FUNCTIONS]
    table += [compare(name, DIMENSION, 2500, 9, SEEDS) for name in ("rastrigin", "plateau")]
    print_table(table)
    missed = [t["function"] for t in table if not t["target_met"]]
    print(f"target (median ≤ fmin2, paired): met on {len(table) - len(missed)} of {len(table)}"
          + (f"; missed: {', '.join(missed)}" if missed else ""))
    figures = {"overhead": rows, "comparison": table, "optimizers": optimizers()}
    write(out_dir, "strategy", figures)
    return figures


if __name__ == "__main__":
    if sys.argv[1:] == ["optimizers"]:
        write(Path("bench-results"), "strategy-optimizers", {"optimizers": optimizers()})
    else:
        main(Path("bench-results"))
