"""Ask/tell BIPOP CMA-ES on the normalized box [0, 1]^d (pycma lives in this package only).

Defaults follow the paper (docs/facts.md, Optimization): BIPOP, 3 restarts, initial elitism
(x0 re-injected until beaten: pycma's ``CMA_elitist="initial"``), tolfun 1e-6, tolx 1e-3,
σ0 = 1/d (the paper's implementation), λ from pycma (4 + ⌊3 ln d⌋). The restart schedule
is :mod:`legbots_core.strategy.bipop`.

Usage (minimization; the coordinator negates a score to maximize it)::

    strategy = Strategy(StrategySettings(dimension=6, seed=7))
    while not strategy.finished:
        cands = strategy.ask()
        strategy.tell({c.id: f(c.x) for c in cands})
    strategy.status.best_f

Every run's first generation carries one extra candidate, the run's x0 (id ``...x0``),
whose value pycma needs for initial elitism. Every run ends with a closing generation:
the distribution's final mean (id ``...mean``), as pycma's ``fmin2`` does
(``eval_final_mean``; the mean is usually better than the best sample), when the budget
affords it, and, after a run stopped by its budget, as many samples of the final
distribution as the budget still affords (fewer than λ; never told to pycma), so that
the last evaluations of a budget are not left unused. Ids are content-derived:
``r{run:03d}.{regime}.g{generation:04d}.c{index:03d}``. A generation is told exactly once,
all candidates together; ``ask()`` while a generation is pending returns it again (so a
resumed coordinator can re-dispatch it). Values told must be finite: a failed
evaluation is told its penalty (legbots_core.scores, :func:`~legbots_core.scores.penalty`).

Plateaus: every failed evaluation scores the same penalty, so a run started among
failures sees generations of equal values, on which pycma stops at once (``tolfun``:
the f range is 0). A generation is *flat* when its best value equals its ⌈0.7 λ⌉-th
best (Hansen, "The CMA Evolution Strategy: A Tutorial", 2016, Appendix B, "escape flat
fitness"); σ is then multiplied by exp(0.2 + c_σ/d_σ) and the run does not stop on the
criteria a flat generation meets by construction (:data:`FLAT_STOPS`). σ grows until
the samples leave the plateau; a run still flat after more than :data:`FLAT_PATIENCE`
generations sampled across the whole box (pycma caps every coordinate's spread, so a
larger σ changes nothing) ends with the reason ``flat`` and BIPOP restarts.
:attr:`Strategy.status` says whether the last generation was flat and the factor σ got.

Randomness: each run samples from its own picklable generator (``randn`` option, pycma's
``seed`` set to NaN), so pycma never touches the global ``np.random`` and the whole state,
pickled by :meth:`Strategy.checkpoint`, resumes exactly, even between ask and tell.
Checkpoints written before the strategy modules became a package name their classes by
the old flat modules; :meth:`Strategy.restore` reads them at their new homes
(:data:`MOVED_MODULES`).
"""

from __future__ import annotations

import io
import math
import pickle
import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Final, cast

import numpy as np
from numpy.typing import NDArray

from legbots_core.strategy.base import Told
from legbots_core.strategy.bipop import (
    Regime,
    RunPlan,
    RunRecord,
    ScheduleParams,
    first_run,
    next_run,
    random_x0,
    regime_totals,
)
from legbots_core.strategy.settings import (
    Candidate,
    StrategyError,
    StrategySettings,
    StrategyStatus,
    TellError,
)

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Could not import matplotlib")
    import cma

__all__ = ["Candidate", "Strategy", "StrategyError", "StrategySettings", "StrategyStatus",
           "TellError"]

CHECKPOINT_MAGIC: Final = b"LEGBOTS-STRATEGY"
CHECKPOINT_VERSION: Final = 2  # 2: flat-generation state and the final-mean generation

MOVED_MODULES: Final = {
    "legbots_core.strategy": "legbots_core.strategy.cmaes",
    "legbots_core.strategy_bipop": "legbots_core.strategy.bipop",
    "legbots_core.strategy_settings": "legbots_core.strategy.settings",
}
"""Where the classes a version-2 checkpoint pickled by their flat module's name live now
(``Randn`` and ``_Pending``; ``StrategySettings``, ``Candidate``; ``RunPlan``, ...)."""


def _rehash_solution_dicts(es: Any) -> None:
    """Key pycma's solution archives again with this process's ``hash``.

    pycma keys them (``SolutionDict``) by ``hash(x.tobytes())``, and Python salts the
    hash of bytes per process (``PYTHONHASHSEED``): restored in another process, an
    archive would miss the samples it holds, and ``tell`` would map them back to the
    genotype by the inverse bound transform instead of taking the stored one, so the
    resumed run drifts from the live one after its first generation. Every archive
    keeps its keys' arrays (``_unhashed_keys``); they are hashed again here.
    """
    seen: set[int] = set()

    def walk(obj: Any, depth: int) -> None:
        if id(obj) in seen or depth > 3:
            return
        seen.add(id(obj))
        if isinstance(obj, cma.utilities.utils.SolutionDict):
            _rehash(obj)
            return
        for value in getattr(obj, "__dict__", {}).values():
            walk(value, depth + 1)

    walk(es, 0)


def _rehash(d: Any) -> None:
    """One ``SolutionDict`` keyed by this process's hash of its keys' arrays."""
    new = {old: d.key(d._unhashed_keys[old]) if old in d._unhashed_keys else old
           for old in {*d.data, *d.data_with_same_key, *d._unhashed_keys}}
    d.data = {new[k]: v for k, v in d.data.items()}
    d.data_with_same_key = {new.get(k, k): v for k, v in d.data_with_same_key.items()}
    d._unhashed_keys = {new.get(k, k): v for k, v in d._unhashed_keys.items()}


class _Unpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that finds a class of a moved module at its new home."""

    def find_class(self, module: str, name: str) -> Any:
        return super().find_class(MOVED_MODULES.get(module, module), name)


_ID = re.compile(r"^r(\d{3,})\.(default|large|small)\.g(\d{4,})\.(x0|mean|c\d{3,})$")

X0_INDEX: Final = -1
"""``Candidate.index`` of a run's x0."""

MEAN_INDEX: Final = -2
"""``Candidate.index`` of a run's final mean."""

FLAT_STOPS: Final = frozenset({"tolfun", "tolfunhist", "tolfunrel", "tolflatfitness",
                               "tolstagnation"})
"""pycma stop reasons ignored after a flat generation: equal values meet them trivially."""

FLAT_QUANTILE: Final = 0.7
"""A generation is flat when its best equals its ⌈0.7 λ⌉-th best (Hansen's tutorial)."""

FLAT_WIDE_STD: Final = 1.0 / 3.0
"""Every coordinate's standard deviation at least this (a third of the box, pycma's
``maxstd_boundrange``): the samples cover the box and a larger σ cannot widen them."""

FLAT_PATIENCE: Final = 3
"""A run ends ("flat") after more than this many consecutive flat generations sampled
that wide (pycma's default ``tolflatfitness`` is 3 flat iterations)."""


def is_flat(values: Sequence[float]) -> bool:
    """True when the best of ``values`` (λ ≥ 1 samples) equals the ⌈0.7 λ⌉-th best."""
    ranked = sorted(values)
    return ranked[0] == ranked[math.ceil(FLAT_QUANTILE * len(ranked)) - 1]


def flat_sigma_factor(cs: float, damps: float) -> float:
    """exp(0.2 + c_σ/d_σ), the step-size factor after a flat generation (Hansen's tutorial)."""
    return math.exp(0.2 + cs / damps)


class Randn:
    """Picklable Gaussian sampler for pycma's ``randn`` option: ``randn(lam, n)`` -> (lam, n)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, lam: int, n: int) -> NDArray[np.float64]:
        return self.rng.standard_normal((lam, n))


def candidate_id(run: int, regime: Regime, generation: int, index: int) -> str:
    """The id of a candidate; ``index`` :data:`X0_INDEX` or :data:`MEAN_INDEX` names the
    run's x0 or final mean."""
    tail = {X0_INDEX: "x0", MEAN_INDEX: "mean"}.get(index, f"c{index:03d}")
    return f"r{run:03d}.{regime}.g{generation:04d}.{tail}"


@dataclass(frozen=True)
class _Pending:
    """An asked generation waiting for its values."""

    run: int
    generation: int
    candidates: tuple[Candidate, ...]
    samples: tuple[NDArray[np.float64], ...]  # pycma's own arrays, told back unchanged
    x0: NDArray[np.float64] | None
    final_mean: bool = False  # the generation that closes a run: its mean (and samples)


def _schedule_params(s: StrategySettings) -> ScheduleParams:
    return ScheduleParams(dimension=s.dimension, popsize=s.resolved_popsize,
                          sigma0=s.resolved_sigma0, seed=s.seed, restarts=s.restarts,
                          bipop=s.bipop, max_evaluations=s.max_evaluations, elitism=s.elitism)


class Strategy:
    """BIPOP CMA-ES with ask/tell, exact checkpoints and a content-derived candidate identity.

    Attributes are private; read them through :attr:`status`, :attr:`runs`,
    :attr:`finished` and :attr:`settings`.
    """

    def __init__(self, settings: StrategySettings) -> None:
        self._settings = settings
        self._params = _schedule_params(settings)
        self._runs: tuple[RunRecord, ...] = ()
        self._plan: RunPlan | None = first_run(self._params)
        self._es: Any = self._new_es(self._plan)
        self._generation = 0
        self._run_evals = 0
        self._run_best = math.inf
        self._evaluations = 0
        self._best: tuple[tuple[float, ...], float] | None = None
        self._pending: _Pending | None = None
        self._closing: tuple[str, ...] | None = None  # stop reasons; the final mean is due
        self._flat = False  # the last generation told was flat ...
        self._sigma_boost = 1.0  # ... and σ was multiplied by this
        self._run_flat = 0  # flat generations in the current run
        self._wide_flat = 0  # consecutive flat generations sampled box-wide

    # ----------------------------------------------------------------- pycma
    def _new_es(self, plan: RunPlan) -> Any:
        s = self._settings
        x0 = s.x0 if s.x0 is not None else random_x0(s.seed, plan.index, s.dimension)
        opts = {"bounds": [0.0, 1.0], "popsize": plan.popsize, "tolfun": s.tolfun,
                "tolx": s.tolx, "CMA_elitist": "initial" if s.elitism else False,
                "seed": math.nan, "randn": Randn(plan.seed), "verbose": -9, "verb_log": 0,
                "verb_disp": 0}
        return cma.CMAEvolutionStrategy(list(x0), plan.sigma0, opts)

    # ------------------------------------------------------------ properties
    @property
    def settings(self) -> StrategySettings:
        """The frozen settings this strategy was built with."""
        return self._settings

    @property
    def runs(self) -> tuple[RunRecord, ...]:
        """Every finished run, in order (the BIPOP schedule so far)."""
        return self._runs

    @property
    def finished(self) -> bool:
        """True when restarts are exhausted or the budget cannot pay for another generation."""
        return self._plan is None

    @property
    def status(self) -> StrategyStatus:
        """A frozen snapshot of where the strategy stands."""
        plan = self._plan if self._plan is not None else self._runs[-1].plan
        best_x, best_f = self._best if self._best is not None else (None, math.inf)
        return StrategyStatus(
            run=plan.index, regime=plan.regime, large_restart=plan.large_restart,
            popsize=plan.popsize, generation=self._generation,
            sigma=float(self._es.sigma),
            best_x=best_x, best_f=best_f, evaluations=self._evaluations,
            finished=self._plan is None, pending=self._pending is not None,
            flat=self._flat, sigma_boost=self._sigma_boost)

    # --------------------------------------------------------------- ask/tell
    def ask(self) -> list[Candidate]:
        """The candidates of the next generation (the pending one again if not told yet).

        Raises:
            StrategyError: the strategy is finished.
        """
        if self._pending is not None:
            return list(self._pending.candidates)
        plan = self._plan
        if plan is None:
            raise StrategyError("the strategy is finished; nothing to ask")
        if self._closing is not None:
            cands = [self._candidate(plan, MEAN_INDEX, self._mean())]
            left = 0 if plan.budget is None else plan.budget - self._run_evals - 1
            if "budget" in self._closing and left > 0:
                extra = tuple(np.asarray(x, dtype=np.float64) for x in self._es.ask(left))
                cands.extend(self._candidate(plan, i, x) for i, x in enumerate(extra))
            self._pending = _Pending(plan.index, self._generation, tuple(cands), (), None, True)
            return cands
        samples = tuple(np.asarray(x, dtype=np.float64) for x in self._es.ask())
        x0 = self._mean() if self._generation == 0 and self._settings.elitism else None
        cands = []
        if x0 is not None:
            cands.append(self._candidate(plan, X0_INDEX, x0))
        cands.extend(self._candidate(plan, i, x) for i, x in enumerate(samples))
        self._pending = _Pending(plan.index, self._generation, tuple(cands), samples, x0)
        return cands

    def _mean(self) -> NDArray[np.float64]:
        """The distribution mean in [0, 1]^d, shape (d,), as pycma's ``fmin`` evaluates it."""
        es = self._es
        return np.asarray(es.to_phenotype(es.mean, copy=True,
                                          into_bounds=es.boundary_handler.repair,
                                          archive=es.sent_solutions), dtype=np.float64)

    def _candidate(self, plan: RunPlan, index: int, x: NDArray[np.float64]) -> Candidate:
        inside = np.clip(x, 0.0, 1.0)  # pycma's bound transform already keeps x in [0, 1]
        return Candidate(id=candidate_id(plan.index, plan.regime, self._generation, index),
                         x=tuple(float(v) for v in inside), run=plan.index, regime=plan.regime,
                         generation=self._generation, index=index)

    def tell(self, results: Mapping[str, Told]) -> None:
        """Give the values (minimized) of every candidate of the pending generation, once.

        Args:
            results: candidate id -> finite value, exactly the ids of the pending generation.

        Raises:
            TellError: nothing pending, a missing, unknown or already told id, or a value
                that is not a finite float.
        """
        pending = self._checked(results)
        results = cast(Mapping[str, float], results)  # checked: one number per candidate
        values = [float(results[c.id]) for c in pending.candidates]
        es = self._es
        if pending.final_mean:
            es.best.update([np.asarray(c.x) for c in pending.candidates], es.sent_solutions,
                           values, es.countevals + len(values))
            es.countevals += len(values)
            self._flat, self._sigma_boost = False, 1.0
        else:
            if pending.x0 is not None:
                f0, values = values[0], values[1:]
                es.f0 = f0
                es.best.update([pending.x0], es.sent_solutions, [f0], 1)
                es.countevals += 1
            wide = float(np.min(es.stds)) >= FLAT_WIDE_STD  # as this generation was sampled
            es.tell(list(pending.samples), values)
            self._flat = is_flat(values)
            self._wide_flat = self._wide_flat + 1 if self._flat and wide else 0
            self._sigma_boost = (flat_sigma_factor(es.adapt_sigma.cs, es.adapt_sigma.damps)
                                 if self._flat else 1.0)
            es.sigma *= self._sigma_boost
            self._run_flat += self._flat
        n = len(pending.candidates)
        self._evaluations += n
        self._run_evals += n
        self._generation += 1
        for c in pending.candidates:
            f = float(results[c.id])
            self._run_best = min(self._run_best, f)
            if self._best is None or f < self._best[1]:
                self._best = (c.x, f)
        self._pending = None
        if pending.final_mean:
            assert self._closing is not None
            self._end_run(self._closing)
        else:
            self._maybe_end_run()

    def _checked(self, results: Mapping[str, Told]) -> _Pending:
        """The pending generation, after checking ``results`` against it."""
        pending = self._pending
        expected = {} if pending is None else {c.id: c for c in pending.candidates}
        unknown = [k for k in results if k not in expected]
        if unknown:
            told = [k for k in unknown if self._already_told(k)]
            if told:
                raise TellError(f"candidate(s) already told: {sorted(told)}")
            if pending is not None:
                raise TellError(f"unknown candidate id(s) {sorted(unknown)}; the pending "
                                f"generation is r{pending.run:03d} g{pending.generation:04d}")
        if pending is None:
            raise TellError("no generation is pending: call ask() before tell()")
        missing = [k for k in expected if k not in results]
        if missing:
            raise TellError(f"missing value(s) for {len(missing)} candidate(s): {missing}; tell "
                            "all candidates of a generation at once")
        for k, v in results.items():
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise TellError(f"value of {k} is not a number: {v!r}")
            if not math.isfinite(float(v)):
                raise TellError(f"value of {k} is {v}: tell a failure its penalty (scores.penalty)")
        return pending

    def _already_told(self, key: str) -> bool:
        m = _ID.match(key)
        if m is None:
            return False
        run, gen = int(m.group(1)), int(m.group(3))
        if self._plan is None:
            return run <= self._runs[-1].plan.index
        if run < self._plan.index:
            return True
        return run == self._plan.index and gen < self._generation

    def _maybe_end_run(self) -> None:
        """End the run if pycma says so (flat-trivial reasons aside), if it stays flat at a
        box-wide spread, or if its budget is spent.

        The closing generation is due next when the run's budget affords its mean; a run
        stopped by its budget keeps one evaluation for the mean.
        """
        plan = self._plan
        assert plan is not None
        ignored = FLAT_STOPS if self._flat else frozenset()
        stops = {str(k) for k in dict(self._es.stop()) if k not in ignored}
        if self._wide_flat > FLAT_PATIENCE:
            stops.add("flat")
        reasons = tuple(sorted(stops))
        left = None if plan.budget is None else plan.budget - self._run_evals
        if not reasons and left is not None and left < plan.popsize + 1:
            reasons = ("budget",)
        if not reasons:
            return
        if left is None or left >= 1:
            self._closing = reasons
        else:
            self._end_run(reasons)

    def _end_run(self, reasons: tuple[str, ...]) -> None:
        plan = self._plan
        assert plan is not None
        record = RunRecord(plan, self._run_evals, self._run_best, reasons, self._run_flat)
        self._runs = (*self._runs, record)
        self._plan = next_run(self._params, self._runs)
        self._generation = 0
        self._run_evals = 0
        self._run_best = math.inf
        self._run_flat = 0
        self._wide_flat = 0
        self._closing = None
        if self._plan is not None:  # once finished, the last run's ES stays for inspection
            self._es = self._new_es(self._plan)

    def extend_budget(self, max_evaluations: int) -> None:
        """Raise the global evaluation budget to ``max_evaluations`` (a run continued).

        The current run's budget grows by the evaluations added (a small run's no further
        than its share of the BIPOP schedule), and a run closing only because its budget
        ran out is not closed. A finished strategy whose last run was ended by the budget
        alone takes that run up again where it stopped (its CMA-ES state, its generation
        count: candidate ids are never reused); otherwise it asks the schedule for its
        next run with the larger budget, and stays finished when its restarts are used up
        or the added budget cannot pay for a generation. What follows is deterministic
        but not what the larger budget would have given from the start: the ended run's
        closing generation (its mean, and the samples the last evaluations bought) was
        evaluated, and is not told to the CMA-ES.

        Raises:
            StrategyError: a budget that is not larger, or a strategy with a generation
                asked and not told.
        """
        old = self._settings.max_evaluations
        if old is None or max_evaluations <= old:
            raise StrategyError(f"the budget can only grow: {old} -> {max_evaluations}")
        if self._pending is not None:
            raise StrategyError("a generation is pending: tell it before extending the budget")
        self._settings = replace(self._settings, max_evaluations=max_evaluations)
        self._params = _schedule_params(self._settings)
        if self._plan is None:
            last = self._runs[-1]
            if last.stop != ("budget",):
                self._plan = next_run(self._params, self._runs)
                if self._plan is not None:
                    self._es = self._new_es(self._plan)
                return
            self._reopen(last)  # the budget alone ended it: its CMA-ES goes on
        plan = self._plan
        assert plan is not None
        if plan.budget is not None:  # the remaining global budget, or a small run's share
            budget = plan.budget + max_evaluations - old
            if plan.regime == "small":  # its natural share caps it (Hansen 2009)
                larges = [r for r in self._runs if r.plan.regime == "large"]
                small_total, large_total = regime_totals(self._runs)
                budget = min(budget, larges[-1].evaluations // 2, large_total - small_total)
            self._plan = replace(plan, budget=budget)
        if self._closing == ("budget",):
            self._closing = None

    def _reopen(self, last: RunRecord) -> None:
        """Make ``last`` (the run a finished strategy ended by its budget alone, whose ES
        is still there) the current run again, as it stood when it ended."""
        es = self._es
        opening = 1 if self._settings.elitism else 0  # x0, told with the first generation
        closed = last.evaluations > es.countiter * last.plan.popsize + opening
        self._runs = self._runs[:-1]
        self._plan = last.plan
        self._generation = int(es.countiter) + closed  # candidate ids go on, never reused
        self._run_evals, self._run_best = last.evaluations, last.best_f
        self._run_flat, self._wide_flat = last.flat_generations, 0
        self._closing = None

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self) -> bytes:
        """The whole state as bytes: header, version, then a pickle of our own state.

        Only restore blobs this program wrote (pickle must never read untrusted data).
        """
        header = CHECKPOINT_MAGIC + CHECKPOINT_VERSION.to_bytes(2, "big")
        return header + pickle.dumps(self.__dict__, protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, blob: bytes, expected: StrategySettings | None = None) -> Strategy:
        """The strategy saved by :meth:`checkpoint`, identical in every later ask and tell.

        Args:
            blob: bytes from :meth:`checkpoint`.
            expected: if given, the settings the checkpoint must have been made with (a
                resumed experiment whose optimizer settings changed must start afresh).

        Raises:
            StrategyError: the blob is not a strategy checkpoint, has another version, or
                was made with other settings than ``expected``.
        """
        n = len(CHECKPOINT_MAGIC)
        if blob[:n] != CHECKPOINT_MAGIC:
            raise StrategyError("not a legbots strategy checkpoint")
        version = int.from_bytes(blob[n:n + 2], "big")
        if version != CHECKPOINT_VERSION:
            raise StrategyError(f"strategy checkpoint version {version}; this legbots reads "
                                f"version {CHECKPOINT_VERSION}")
        state = _Unpickler(io.BytesIO(blob[n + 2:])).load()
        obj = cls.__new__(cls)
        obj.__dict__.update(state)
        _rehash_solution_dicts(obj._es)
        if expected is not None and obj.settings != expected:
            raise StrategyError(f"the checkpoint was made with other strategy settings: "
                                f"{obj.settings} (expected {expected})")
        return obj
