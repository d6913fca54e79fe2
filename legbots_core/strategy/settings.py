"""Values of the optimizer strategy: settings, candidates, status, errors and penalties.

No pycma here; :mod:`legbots_core.strategy.cmaes` is the one module that drives it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from legbots_core.errors import LegbotsError
from legbots_core.strategy.bipop import Regime, default_popsize

OptimizerName = Literal["bipop", "tpe", "optuna-cmaes", "nsga2", "random"]
OPTIMIZERS: tuple[OptimizerName, ...] = ("bipop", "tpe", "optuna-cmaes", "nsga2", "random")
"""``[optimizer] name``: legbots' BIPOP CMA-ES, Optuna's TPE, Optuna's CMA-ES with IPOP
restarts, Optuna's NSGA-II, uniform random search (docs/optimizers.md)."""

SINGLE_OBJECTIVE: frozenset[str] = frozenset({"bipop", "optuna-cmaes"})
"""Optimizers of one objective only."""


class StrategyError(LegbotsError):
    """Bad strategy settings, a finished strategy asked again, or a bad checkpoint."""


class TellError(StrategyError):
    """``tell`` got a missing, unknown or already told candidate id, or a non-finite value."""


@dataclass(frozen=True)
class StrategySettings:
    """Fixed settings of a BIPOP CMA-ES on [0, 1]^d (defaults: docs/facts.md, Optimization).

    Attributes:
        dimension: d, number of normalized parameters (≥ 1).
        x0: start point in [0, 1]^d, shape (d,) (e.g. the defaults' normalized vector);
            None draws a uniform random start for every run from the seed.
        sigma0: initial step size in normalized units; None means 1/d (the paper's
            implementation).
        seed: master seed (≥ 1; pycma's 0 or None would mean "from the clock").
        restarts: number of large-population restarts after the first run.
        bipop: interleave small-population runs (False: IPOP restarts only).
        popsize: λ_def of the first run; None is pycma's default 4 + ⌊3 ln d⌋.
        tolfun: pycma ``tolfun`` (stop when the f range of recent generations is below).
        tolx: pycma ``tolx`` (stop when every coordinate's spread is below).
        max_evaluations: global evaluation budget (None: only restarts limit it).
        elitism: initial elitism (x0 re-injected until beaten, pycma "initial").
        name: the optimizer (:data:`OPTIMIZERS`); every other one evaluates generations of
            ``resolved_popsize`` candidates until ``max_evaluations`` (which it needs).
        objectives: number of values told per candidate (more than one: a Pareto search,
            not for the optimizers of :data:`SINGLE_OBJECTIVE`).
    """

    dimension: int
    x0: tuple[float, ...] | None = None
    sigma0: float | None = None
    seed: int = 1
    restarts: int = 3
    bipop: bool = True
    popsize: int | None = None
    tolfun: float = 1e-6
    tolx: float = 1e-3
    max_evaluations: int | None = None
    elitism: bool = True
    name: OptimizerName = "bipop"
    objectives: int = 1

    def __post_init__(self) -> None:
        if self.name not in OPTIMIZERS:
            raise StrategyError(f"unknown optimizer {self.name!r}; known: {', '.join(OPTIMIZERS)}")
        if isinstance(self.objectives, bool) or not isinstance(self.objectives, int) \
                or self.objectives < 1:
            raise StrategyError(f"objectives must be an integer ≥ 1, got {self.objectives!r}")
        if self.objectives > 1 and self.name in SINGLE_OBJECTIVE:
            raise StrategyError(f"{self.name} optimizes one objective, not {self.objectives}")
        if self.name != "bipop" and self.max_evaluations is None:
            raise StrategyError(f"{self.name} needs a budget of evaluations (max_evaluations)")
        if isinstance(self.dimension, bool) or not isinstance(self.dimension, int) \
                or self.dimension < 1:
            raise StrategyError(f"dimension must be an integer ≥ 1, got {self.dimension!r}")
        if self.x0 is not None:
            object.__setattr__(self, "x0", tuple(float(v) for v in self.x0))
            assert self.x0 is not None
            if len(self.x0) != self.dimension:
                raise StrategyError(f"x0 has {len(self.x0)} values, dimension is "
                                    f"{self.dimension}")
            if not all(0.0 <= v <= 1.0 for v in self.x0):
                raise StrategyError(f"x0 must lie in [0, 1]^d, got {self.x0}")
        if self.sigma0 is not None and not (math.isfinite(self.sigma0) and self.sigma0 > 0):
            raise StrategyError(f"sigma0 must be a finite number > 0, got {self.sigma0!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 1:
            raise StrategyError(f"seed must be an integer ≥ 1 (0 means 'from the clock' in "
                                f"pycma), got {self.seed!r}")
        if not isinstance(self.restarts, int) or self.restarts < 0:
            raise StrategyError(f"restarts must be an integer ≥ 0, got {self.restarts!r}")
        if self.popsize is not None and (not isinstance(self.popsize, int) or self.popsize < 2):
            raise StrategyError(f"popsize must be an integer ≥ 2, got {self.popsize!r}")
        for name in ("tolfun", "tolx"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise StrategyError(f"{name} must be a finite number ≥ 0, got {v!r}")
        first_generation = self.resolved_popsize + (1 if self.elitism else 0)
        if self.max_evaluations is not None and (
                not isinstance(self.max_evaluations, int)
                or self.max_evaluations < first_generation):
            raise StrategyError(f"max_evaluations must be an integer ≥ {first_generation} "
                                f"(one generation), got {self.max_evaluations!r}")

    @property
    def resolved_popsize(self) -> int:
        """λ_def: the given popsize or pycma's default for the dimension."""
        return self.popsize if self.popsize is not None else default_popsize(self.dimension)

    @property
    def resolved_sigma0(self) -> float:
        """σ0: the given value or 1/d."""
        return self.sigma0 if self.sigma0 is not None else 1.0 / self.dimension


@dataclass(frozen=True)
class Candidate:
    """One point to evaluate.

    Attributes:
        id: content-derived id, ``r{run:03d}.{regime}.g{generation:04d}.{c{index:03d}|x0}``.
        x: normalized vector in [0, 1]^d, shape (d,).
        run: 0-based run index.
        regime: "default", "large" or "small".
        generation: 0-based generation within the run.
        index: position in the generation's samples; -1 for the run's x0.
    """

    id: str
    x: tuple[float, ...]
    run: int
    regime: Regime
    generation: int
    index: int


@dataclass(frozen=True)
class StrategyStatus:
    """Snapshot for progress displays and ledgers.

    Attributes:
        run: current run index (the last run once finished).
        regime: regime of that run.
        large_restart: k of the last large run (λ_large = λ_def · 2^k).
        popsize: λ of the current run.
        generation: generations told in the current run.
        sigma: pycma's current step size (the last run's final one once finished).
        best_x: best normalized vector over all runs, shape (d,), or None before any tell.
        best_f: its value (inf before any tell).
        evaluations: candidates told so far.
        finished: restarts exhausted or budget used.
        pending: a generation is asked and not told yet.
        flat: the last generation told was flat (its best equal to its ⌈0.7 λ⌉-th best:
            all penalties, say); the run went on with a larger σ.
        sigma_boost: the factor σ was multiplied by after that generation
            (exp(0.2 + c_σ/d_σ) when flat, else 1).
    """

    run: int
    regime: Regime
    large_restart: int
    popsize: int
    generation: int
    sigma: float
    best_x: tuple[float, ...] | None
    best_f: float
    evaluations: int
    finished: bool
    pending: bool
    flat: bool = False
    sigma_boost: float = 1.0

