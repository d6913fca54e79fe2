"""The BIPOP restart schedule (Hansen 2009), as pure functions over settings and run records.

N. Hansen, "Benchmarking a BI-population CMA-ES on the BBOB-2009 function testbed",
GECCO 2009 workshop. After a first run with the default population λ_def and σ0, two
regimes are interleaved:

- **large** (IPOP): the k-th large run has λ = λ_def · 2^k and σ0; its number of
  evaluations is not limited (apart from the global budget).
- **small**: λ_s = ⌊λ_def · (½ · λ_l / λ_def)^(U₁²)⌋ with λ_l the population of the last
  large run, σ = σ0 · 10^(−2·U₂), U₁, U₂ uniform on [0, 1); its budget is at most half
  the evaluations of the last large run and at most what keeps the total of small runs
  below the total of large runs.

The next run is small when that budget affords at least one generation, else large.
The first run's evaluations count on the small side, as in Hansen's own code (pycma's
``fmin`` says "its budget accounting is the same as in case of small population"), so
the second run is always large. The strategy ends after the large run k = ``restarts``
(small runs do not count as restarts), or when the global budget cannot afford the
next run's first generation.

Known difference from pycma's ``fmin2(..., bipop=True)``: pycma draws λ_s with the
ratio λ_l / λ_def instead of ½ · λ_l / λ_def (small populations up to λ_l, not λ_l / 2)
and draws U from the global ``np.random``. This module follows the paper's formula and
draws from generators derived from the settings' seed and the run index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

Regime = Literal["default", "large", "small"]

_PURPOSE_RUN_SEED = 1
_PURPOSE_BIPOP_DRAWS = 2
_PURPOSE_X0 = 3


def default_popsize(dimension: int) -> int:
    """pycma's default population size, 4 + ⌊3 ln d⌋."""
    return 4 + math.floor(3.0 * math.log(dimension))


def derived_rng(seed: int, run: int, purpose: int) -> np.random.Generator:
    """A generator that depends only on (seed, run index, purpose), never on the clock."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(run, purpose)))


def run_seed(seed: int, run: int) -> int:
    """The seed (≥ 1) of run ``run``'s Gaussian sampler."""
    return int(derived_rng(seed, run, _PURPOSE_RUN_SEED).integers(1, 2**31 - 1))


def random_x0(seed: int, run: int, dimension: int) -> tuple[float, ...]:
    """Uniform random start of run ``run`` in [0, 1]^d, shape (d,)."""
    return tuple(float(v) for v in derived_rng(seed, run, _PURPOSE_X0).random(dimension))


@dataclass(frozen=True)
class RunPlan:
    """One CMA-ES run of the schedule, fixed before the run starts.

    Attributes:
        index: 0-based run number over the whole strategy.
        regime: "default" (the first run), "large" or "small".
        large_restart: k of the last large run started (0 for the default run); a large
            run has λ = λ_def · 2^k.
        popsize: λ of this run.
        sigma0: initial step size of this run (normalized units).
        budget: most evaluations this run may use (None: unlimited).
        seed: seed of the run's private Gaussian sampler.
    """

    index: int
    regime: Regime
    large_restart: int
    popsize: int
    sigma0: float
    budget: int | None
    seed: int


@dataclass(frozen=True)
class RunRecord:
    """A finished run: its plan, the evaluations it used, its best f, why it stopped and
    how many of its generations were flat (σ boosted, see :mod:`legbots_core.strategy.cmaes`)."""

    plan: RunPlan
    evaluations: int
    best_f: float
    stop: tuple[str, ...]
    flat_generations: int = 0


@dataclass(frozen=True)
class ScheduleParams:
    """The settings the schedule depends on (a projection of ``StrategySettings``)."""

    dimension: int
    popsize: int
    sigma0: float
    seed: int
    restarts: int
    bipop: bool
    max_evaluations: int | None
    elitism: bool


def regime_totals(runs: tuple[RunRecord, ...]) -> tuple[int, int]:
    """(small-side, large-side) evaluation totals; the default run counts as small."""
    small = sum(r.evaluations for r in runs if r.plan.regime != "large")
    large = sum(r.evaluations for r in runs if r.plan.regime == "large")
    return small, large


def small_popsize(popsize_default: int, popsize_large: int, u: float) -> int:
    """λ_s = ⌊λ_def · (½ · λ_l / λ_def)^(u²)⌋ (Hansen 2009), u in [0, 1)."""
    ratio = float((0.5 * popsize_large / popsize_default) ** (u * u))
    return math.floor(popsize_default * ratio)


def small_sigma(sigma0: float, u: float) -> float:
    """σ = σ0 · 10^(−2u) (Hansen 2009), u in [0, 1)."""
    return sigma0 * float(10.0 ** (-2.0 * u))


def first_run(p: ScheduleParams) -> RunPlan:
    """The default run: λ_def, σ0, the whole global budget."""
    return RunPlan(index=0, regime="default", large_restart=0, popsize=p.popsize,
                   sigma0=p.sigma0, budget=p.max_evaluations, seed=run_seed(p.seed, 0))


def next_run(p: ScheduleParams, runs: tuple[RunRecord, ...]) -> RunPlan | None:
    """The run that follows ``runs`` (finished runs, in order), or None when the strategy ends.

    Args:
        p: schedule settings.
        runs: every finished run so far (at least the default run).

    Returns:
        The next plan, or None after the last large restart or when the remaining
        global budget cannot pay for the next run's first generation.
    """
    if not runs:
        return first_run(p)
    index = len(runs)
    larges = [r for r in runs if r.plan.regime == "large"]
    if len(larges) >= p.restarts:
        return None
    used = sum(r.evaluations for r in runs)
    remaining = None if p.max_evaluations is None else p.max_evaluations - used
    first_gen = 1 if p.elitism else 0  # x0 is evaluated in every run's first generation
    if p.bipop and larges:
        u_pop, u_sigma = derived_rng(p.seed, index, _PURPOSE_BIPOP_DRAWS).random(2)
        small_total, large_total = regime_totals(runs)
        lam = small_popsize(p.popsize, larges[-1].plan.popsize, float(u_pop))
        budget = min(larges[-1].evaluations // 2, large_total - small_total)
        if remaining is not None:
            budget = min(budget, remaining)
        if budget >= lam + first_gen:
            return RunPlan(index=index, regime="small", large_restart=len(larges),
                           popsize=lam, sigma0=small_sigma(p.sigma0, float(u_sigma)),
                           budget=budget, seed=run_seed(p.seed, index))
    k = len(larges) + 1
    lam = p.popsize * 2**k
    if remaining is not None and remaining < lam + first_gen:
        return None
    return RunPlan(index=index, regime="large", large_restart=k, popsize=lam, sigma0=p.sigma0,
                   budget=remaining, seed=run_seed(p.seed, index))
