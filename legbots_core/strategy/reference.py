"""pycma's own BIPOP (``cma.fmin2(..., bipop=True)``) and test functions on [0, 1]^d.

The reference our :class:`legbots_core.strategy.cmaes.Strategy` is compared with (tests and
``tests/benchmarks/bench_strategy.py``), kept in the strategy package so that pycma is
imported nowhere else. Not used by the optimizer itself.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from legbots_core.scores import PENALTIES, Status
from legbots_core.strategy.bipop import run_seed
from legbots_core.strategy.cmaes import Randn, Strategy
from legbots_core.strategy.settings import StrategySettings

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Could not import matplotlib")
    import cma

Objective = Callable[[ArrayLike], float]

RASTRIGIN_SHIFT = 1.3
"""The Rastrigin optimum sits at x = (5.12 − 1.3) / 10.24 ≈ 0.373 in every coordinate."""


def rastrigin01(x: ArrayLike) -> float:
    """Rastrigin on [0, 1]^d: z = 10.24·x − 5.12 + 1.3, f = 10d + Σ(z² − 10 cos 2πz); min 0."""
    z = 10.24 * np.asarray(x, dtype=np.float64) - 5.12 + RASTRIGIN_SHIFT
    return float(10.0 * z.size + np.sum(z * z - 10.0 * np.cos(2.0 * np.pi * z)))


def rosenbrock01(x: ArrayLike) -> float:
    """Rosenbrock on [0, 1]^d: z = 4·x − 2 (z in [−2, 2]), minimum 0 at x = 0.75."""
    z = 4.0 * np.asarray(x, dtype=np.float64) - 2.0
    return float(np.sum(100.0 * (z[1:] - z[:-1] ** 2) ** 2 + (1.0 - z[:-1]) ** 2))


SPHERE_OPTIMUM = 0.3
"""The sphere and ellipsoid optima sit at x = 0.3 in every coordinate."""

PLATEAU_EDGE = 1.0 / 3.0
"""The plateau's flat penalty covers x_0 < 1/3, a third of the box."""

PLATEAU_OPTIMUM = 0.7
"""The plateau's sphere has its optimum at x = 0.7, outside the flat region."""


def sphere01(x: ArrayLike) -> float:
    """Sphere on [0, 1]^d: f = Σ (x_i − 0.3)²; min 0."""
    z = np.asarray(x, dtype=np.float64) - SPHERE_OPTIMUM
    return float(np.sum(z * z))


def ellipsoid01(x: ArrayLike) -> float:
    """Ellipsoid of condition 1e6 on [0, 1]^d: f = Σ 10^(6 i/(d−1)) (x_i − 0.3)²; min 0."""
    z = np.asarray(x, dtype=np.float64) - SPHERE_OPTIMUM
    scales = 10.0 ** (6.0 * np.arange(z.size) / max(z.size - 1, 1))
    return float(np.sum(scales * z * z))


PLATEAU_VALUE = PENALTIES[Status.FAILED]
"""The flat penalty of :func:`plateau01` (a failure's: one value for all)."""


def plateau01(x: ArrayLike) -> float:
    """A flat penalty on a third of the box, a sphere elsewhere; min 0 at x = 0.7.

    f = PLATEAU_VALUE for x_0 < 1/3 (one value, no slope: what every unstable robot
    scored before penalties were graded; timeouts and failures still do), else
    Σ (x_i − 0.7)². A start with x_0 < 1/3 lies on the plateau.
    """
    z = np.asarray(x, dtype=np.float64)
    if z[0] < PLATEAU_EDGE:
        return PLATEAU_VALUE
    return float(np.sum((z - PLATEAU_OPTIMUM) ** 2))


@dataclass(frozen=True)
class Outcome:
    """One optimization: best value within the budget, evaluations used, number of runs.

    ``best_f_all`` is the best over every evaluation made, budget overshoot included
    (pycma's ``fmin2`` ends a run only after ``maxfevals`` is passed, then evaluates the
    final mean); ours never overshoots, so the two are equal for it.
    """

    best_f: float
    evaluations: int
    runs: int
    best_f_all: float


def run_ours(f: Objective, settings: StrategySettings) -> Outcome:
    """Our BIPOP strategy on ``f`` until it is finished (serial ask/tell loop)."""
    strategy = Strategy(settings)
    while not strategy.finished:
        cands = strategy.ask()
        strategy.tell({c.id: f(c.x) for c in cands})
    status = strategy.status
    return Outcome(status.best_f, status.evaluations, len(strategy.runs), status.best_f)


class BudgetedObjective:
    """``f`` that remembers the best value among its first ``budget`` calls."""

    def __init__(self, f: Objective, budget: int) -> None:
        self.f, self.budget, self.calls, self.best = f, budget, 0, math.inf

    def __call__(self, x: ArrayLike) -> float:
        value = self.f(x)
        self.calls += 1
        if self.calls <= self.budget:
            self.best = min(self.best, value)
        return value


def run_pycma(f: Objective, x0: Sequence[float], sigma0: float, *, seed: int, restarts: int,
              max_evaluations: int, tolfun: float = 1e-6, tolx: float = 1e-3,
              popsize: int | None = None, paired: bool = False) -> Outcome:
    """``cma.fmin2(f, x0, sigma0, opts, restarts=..., bipop=True)`` with the same settings.

    The overall best is ``es.all_best[0]`` (fmin2's returned x is the last run's best);
    ``best_f`` counts only the first ``max_evaluations`` evaluations (the same budget as
    ours), ``best_f_all`` all of them. Initial elitism as ours; pycma draws from the
    global ``np.random``, seeded by its ``seed`` option.

    ``paired``: common random numbers. Run k samples from the generator our run k uses
    (its ``randn``, swapped in at each restart through fmin2's ``init_callback``), and
    the global ``np.random`` (fmin2's BIPOP draws) is seeded from ``seed`` and restored
    afterwards. A run with the same plan as ours is then bit-identical to it, so the
    differences left are those of the restart schedule, the flat-generation rule and the
    final mean, not of sampling luck.
    """
    opts: dict[str, object] = {"bounds": [0.0, 1.0], "tolfun": tolfun, "tolx": tolx,
                               "CMA_elitist": "initial", "seed": seed,
                               "maxfevals": max_evaluations, "verbose": -9, "verb_log": 0,
                               "verb_disp": 0}
    if popsize is not None:
        opts["popsize"] = popsize
    counted = BudgetedObjective(f, max_evaluations)
    runs = itertools.count()

    def same_sampler_as_ours(es: cma.CMAEvolutionStrategy) -> None:
        es.opts["randn"] = es.sm.randn = Randn(run_seed(seed, next(runs)))

    if paired:
        opts.update({"seed": math.nan, "randn": Randn(run_seed(seed, 0))})
    state = np.random.get_state()  # noqa: NPY002 (pycma's BIPOP draws use the global one)
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, es = cma.fmin2(counted, list(x0), sigma0, opts, restarts=restarts, bipop=True,
                              init_callback=same_sampler_as_ours if paired else None)
    finally:
        np.random.set_state(state)  # noqa: NPY002
    best = es.all_best[0].f
    return Outcome(counted.best, int(es.countevals), len(es.all_best) - 1,
                   float(best) if best is not None else math.inf)


def pycma_default_popsize(dimension: int) -> int:
    """The population size pycma picks for ``dimension``."""
    es = cma.CMAEvolutionStrategy(dimension * [0.5], 0.1,
                                  {"verbose": -9, "verb_log": 0, "seed": 1})
    return int(es.popsize)
