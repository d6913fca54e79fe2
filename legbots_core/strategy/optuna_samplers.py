"""Optuna's samplers behind legbots' ask/tell (the one module that imports Optuna).

Each generation asks ``popsize`` trials of an in-memory study through Optuna's own
``study.ask`` / ``study.tell`` and hands them out as candidates; a parameter ``x000`` ...
per normalized coordinate, uniform on [0, 1]. The samplers:

- ``tpe``: :class:`optuna.samplers.TPESampler` (multivariate; several objectives too);
- ``optuna-cmaes``: :class:`optuna.samplers.CmaEsSampler` with BIPOP restarts (``bipop =
  false``: IPOP), mean x0, σ0 and λ from the settings (Optuna 4.3 is the last release that
  restarts: its ``restart_strategy`` falls back to no restarts from 4.4 on);
- ``nsga2``: :class:`optuna.samplers.NSGAIISampler` with population ``popsize``.

Every sampler is seeded from the settings' seed, so asking is deterministic; a checkpoint is
the told history (:class:`legbots_core.strategy.base.Batched`), restored by replaying it
into a fresh study (nothing is pickled). TPE and NSGA-II start from x0 (enqueued as the
first trial); Optuna's CMA-ES starts its mean there.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import optuna

from legbots_core.strategy.base import Batched
from legbots_core.strategy.settings import StrategySettings

optuna.logging.set_verbosity(optuna.logging.WARNING)


def _names(d: int) -> list[str]:
    return [f"x{i:03d}" for i in range(d)]


class OptunaStrategy(Batched):
    """An Optuna study driven a generation at a time (subclasses choose the sampler)."""

    name = "optuna"

    def __init__(self, settings: StrategySettings) -> None:
        super().__init__(settings)
        self._params = _names(settings.dimension)
        self._dist = optuna.distributions.FloatDistribution(0.0, 1.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            sampler = self._sampler(settings)
        self._study = optuna.create_study(
            sampler=sampler, directions=["minimize"] * settings.objectives)
        self._trials: list[optuna.trial.Trial] = []  # the pending generation's

    def _sampler(self, s: StrategySettings) -> optuna.samplers.BaseSampler:
        raise NotImplementedError

    def _sample(self, n: int, generation: int) -> list[tuple[float, ...]]:
        x0 = self._settings.x0
        if generation == 0 and x0 is not None and self.starts_at_x0:
            self._study.enqueue_trial(dict(zip(self._params, x0, strict=True)))
            first = self._study.ask()
            self._trials = [first]
            for p in self._params:
                first.suggest_float(p, 0.0, 1.0)
        else:
            self._trials = []
        out = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            for _ in range(n):
                trial = self._study.ask({p: self._dist for p in self._params})
                self._trials.append(trial)
                out.append(tuple(float(trial.params[p]) for p in self._params))
        return out

    def _learn(self, xs: Sequence[tuple[float, ...]], values: Sequence[tuple[float, ...]]
               ) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            for trial, v in zip(self._trials, values, strict=True):
                self._study.tell(trial, list(v) if len(v) > 1 else v[0])
        self._trials = []


class TPE(OptunaStrategy):
    """Optuna's tree-structured Parzen estimator, multivariate."""

    name = "tpe"

    def _sampler(self, s: StrategySettings) -> optuna.samplers.BaseSampler:
        return optuna.samplers.TPESampler(seed=s.seed, multivariate=True,
                                          n_startup_trials=max(10, s.resolved_popsize))


class OptunaCmaEs(OptunaStrategy):
    """Optuna's CMA-ES (the ``cmaes`` package) with BIPOP or IPOP restarts."""

    name = "optuna-cmaes"
    starts_at_x0 = False  # x0 is the mean of the first run

    def _sampler(self, s: StrategySettings) -> optuna.samplers.BaseSampler:
        x0 = None if s.x0 is None else dict(zip(_names(s.dimension), s.x0, strict=True))
        return optuna.samplers.CmaEsSampler(
            x0=x0, sigma0=s.resolved_sigma0, n_startup_trials=0, seed=s.seed,
            restart_strategy="bipop" if s.bipop else "ipop", popsize=s.resolved_popsize,
            warn_independent_sampling=False)


class NSGA2(OptunaStrategy):
    """Optuna's NSGA-II, population ``popsize`` (one generation of legbots each)."""

    name = "nsga2"

    def _sampler(self, s: StrategySettings) -> optuna.samplers.BaseSampler:
        return optuna.samplers.NSGAIISampler(population_size=s.resolved_popsize, seed=s.seed)
