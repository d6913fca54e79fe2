"""The coordinator: ask a generation, dispatch it, collect, tell once, log, checkpoint.

The loop of DESIGN (Coordinator) around a strategy
(:class:`legbots_core.strategy.base.SearchStrategy`: BIPOP CMA-ES or another optimizer of
:mod:`legbots_core.strategy.registry`):

1. ``ask()`` the next generation (normalized candidates with content ids);
2. decode each candidate into morphology (each parameter rounded to its own
   quantum, whole mm for lengths, as the compiler rounds it) and gait values, and
   into an evaluation request;
3. take results already in the ledger (same memo key: a resumed run re-uses
   finished work), dispatch the rest to the evaluator pool and collect them as
   they complete, matched by candidate id;
4. ``tell()`` the whole generation once (failures carry explicit penalties),
   append every new evaluation and the generation's statistics to the ledger,
   checkpoint the strategy, report progress.

The final result depends only on the experiment: not on the number of workers,
nor on completion order, nor on interruptions (the strategy resumes from its
last checkpoint and re-asks the same generation; the ledger serves what was
already evaluated).

A resumed run trusts only a ledger whose digest chain holds (:func:`store.ledger.verify`):
a record edited or garbled refuses the resume, naming the file and line (repairing is the
caller's explicit choice, ``legbots submit --repair-ledger``). A strategy checkpoint that
is missing or corrupt is rebuilt from the ledger (:func:`rebuild_strategy`): the seeded
strategy asks each recorded generation again and is told the recorded values.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from legbots_core.experiment.binding import SearchSpace
from legbots_core.objectives import minimized, objectives_of
from legbots_core.scores import Status
from legbots_core.sim.episode import task as task_of
from legbots_core.strategy import registry as strategies
from legbots_core.strategy.base import SearchStrategy, Told
from legbots_core.strategy.settings import Candidate, StrategySettings
from services.evaluation import CODE_VERSION, EvalRecord, EvalRequest, ledger_request
from store import ledger as ledgers
from store.ledger import CheckpointError, LedgerCorrupt, LedgerRoot

log = logging.getLogger("legbots.coordinator")


class Pool(Protocol):
    """What the coordinator needs from an evaluator pool (services.actors.EvaluatorPool).

    ``run`` evaluates typed requests and calls ``on_result`` with each record as it
    completes and ``on_event`` with each worker event (a JSON-native dict with
    ``event`` and ``worker``: a death, a restart, a retry, a timeout), which the
    coordinator records as a ``worker`` record of the ledger.
    """

    def run(self, requests: list[EvalRequest],
            on_result: Callable[[EvalRecord], None] | None = None,
            on_event: Callable[[dict[str, Any]], None] | None = None
            ) -> dict[str, EvalRecord]: ...

    def set_best(self, score: float) -> None: ...


@dataclass(frozen=True)
class Problem:
    """The search space and how a candidate becomes an evaluation request.

    Attributes:
        robot: corpus id or robot file path.
        space: what is searched and what is fixed (legbots_core.experiment.binding).
        task: task name.
        duration_s: episode length (None: the task's).
        simulation: the experiment's ``[simulation]`` table.
        seed: evaluation seed (evaluations are deterministic; the seed drives the
            stochastic IK when it is chosen).
        objectives: names of legbots_core.objectives.OBJECTIVES the strategy is told, one
            value each (empty: the score alone).
    """

    robot: str
    space: SearchSpace
    task: str = "walk"
    duration_s: float | None = None
    simulation: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 1
    objectives: tuple[str, ...] = ()

    @property
    def dimension(self) -> int:
        """d = searched morphology + searched gait parameters."""
        return self.space.dimension

    def decode(self, x: tuple[float, ...]) -> tuple[dict[str, float], dict[str, float]]:
        """(robot values, gait values) of a normalized vector; morphology rounded to each
        parameter's quantum (:meth:`legbots_core.experiment.binding.SearchSpace.decode`)."""
        return self.space.decode(np.asarray(x))

    def request(self, c: Candidate) -> EvalRequest:
        """The evaluation request of candidate ``c``."""
        robot, gait = self.decode(c.x)
        return EvalRequest(c.id, self.robot, robot, gait, self.task, self.duration_s,
                           dict(self.simulation), self.seed)

    def told(self, rec: EvalRecord) -> Told:
        """What the strategy is told of ``rec``: its penalized score, or one minimized
        value per objective (legbots_core.objectives)."""
        if not self.objectives:
            return rec.told
        family = task_of(self.task).name
        return minimized(objectives_of(family, self.objectives), rec.status, rec.told,
                         rec.terms)

    def request_of(self, rec: Mapping[str, Any]) -> EvalRequest:
        """The request of a ledger evaluation of this problem."""
        return ledger_request({"robot": self.robot, "task": self.task,
                               "duration_s": self.duration_s, "simulation": self.simulation,
                               "seed": self.seed}, rec)


@dataclass
class Progress:
    """What the progress display shows after each evaluation and generation."""

    generation: int = 0
    run: int = 0
    regime: str = "default"
    popsize: int = 0
    sigma: float = 0.0
    evaluations: int = 0
    new_evaluations: int = 0
    reused: int = 0
    best_score: float = math.inf
    best_terms: dict[str, float] = field(default_factory=dict)
    best_candidate: str = ""
    best_request: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0
    max_evaluations: int | None = None
    finished: bool = False
    failures: int = 0
    not_ok: dict[str, int] = field(default_factory=dict)  # failures by status
    robot_hits: int = 0
    robot_lookups: int = 0
    last_worker: int = -1

    @property
    def evals_per_s(self) -> float:
        """New evaluations per wall second."""
        return self.new_evaluations / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def eta_s(self) -> float | None:
        """Seconds to the evaluation budget at the current rate (None without one)."""
        if self.max_evaluations is None or self.evals_per_s <= 0:
            return None
        return max(0, self.max_evaluations - self.evaluations) / self.evals_per_s


def budget_changes(records: tuple[dict[str, Any], ...]) -> list[tuple[int, int]]:
    """(generations told, evaluation budget before) of each continuation of the run, in
    order: the ``continues`` field of its ``run`` records (``legbots submit --continue``)."""
    out = []
    for r in records:
        c = r.get("continues") if r.get("type") == "run" else None
        if isinstance(c, Mapping):
            out.append((int(c["generations"]), int(c["max_evaluations"])))
    return out


def rebuild_strategy(settings: StrategySettings, problem: Problem,
                     records: tuple[dict[str, Any], ...]) -> SearchStrategy:
    """The strategy after the run's recorded generations, from the ledger alone.

    The seeded strategy asks each generation again (the same candidates: asking is
    deterministic) and is told the value the run told it: the penalized score of the
    candidate's own evaluation record, else of the record its memo key was served from
    (as :meth:`Coordinator.run` takes them). One ``generation`` record is written after
    each tell, so their count is the number of tells to replay. A continued run starts
    from its first budget and has it raised where the ledger says (:func:`budget_changes`).

    Raises:
        CheckpointError: a candidate of a recorded generation has no evaluation in the
            ledger (it was written by other code or other settings).
    """
    evals = [EvalRecord.from_ledger(r) for r in records if r.get("type") == "evaluation"]
    by_id = {r.candidate_id: r for r in evals}
    memo = {r.memo_key: r for r in evals if r.memo_key}
    changes = budget_changes(records)
    budgets = [b for _, b in changes[1:]] + [settings.max_evaluations]
    strategy = strategies.new_strategy(replace(settings, max_evaluations=changes[0][1])
                                       if changes else settings)
    told = sum(r.get("type") == "generation" for r in records)
    for g in range(told + 1):
        while changes and changes[0][0] == g:
            changes.pop(0)
            budget = budgets.pop(0)
            assert budget is not None
            strategy.extend_budget(budget)
        if g == told:
            break
        if strategy.finished:
            raise CheckpointError(f"the ledger records more generations than the strategy "
                                  f"asks ({g} asked): it cannot be rebuilt")
        values: dict[str, Told] = {}
        for c in strategy.ask():
            rec = by_id.get(c.id) or memo.get(problem.request(c).memo_key())
            if rec is None:
                raise CheckpointError(f"candidate {c.id} of generation {g} has no evaluation "
                                      "in the ledger: the strategy cannot be rebuilt")
            values[c.id] = problem.told(rec)
        strategy.tell(values)
    return strategy


def restore_strategy(root: LedgerRoot, run_id: str, settings: StrategySettings,
                     problem: Problem, records: tuple[dict[str, Any], ...]
                     ) -> tuple[SearchStrategy | None, str | None]:
    """The strategy of the run's last checkpoint, rebuilt from the ledger
    (:func:`rebuild_strategy`) if its blob is missing or corrupt or was never written
    after a recorded generation; None for a run not begun.

    Returns:
        (the strategy or None, why it was rebuilt or None).
    """
    generations = sum(r.get("type") == "generation" for r in records)
    try:
        blob = ledgers.load_checkpoint(root, run_id, "strategy", records)
    except CheckpointError as e:
        reason = str(e)
    else:
        if blob is not None:
            return strategies.restore_strategy(blob, expected=settings), None
        if generations == 0:
            return None, None
        reason = f"run {run_id!r}: no strategy checkpoint after {generations} generations"
    strategy = rebuild_strategy(settings, problem, records)
    log.warning("%s: strategy rebuilt from the %d generations of the ledger", reason,
                generations)
    return strategy, reason


def run_record(run_id: str, problem: Problem, meta: Mapping[str, Any]) -> dict[str, Any]:
    """The fields of a ledger's ``run`` record: what the run is (for ``legbots runs``,
    ``best``, ``replay``), ``meta`` last."""
    return {"run_id": run_id, "robot": problem.robot, "task": problem.task,
            "dimension": problem.dimension, "code_version": CODE_VERSION, **meta}


class Coordinator:
    """Drives one run to completion (or until ``stop()`` / the wall budget).

    Args:
        run_id: the run's id (ledger name).
        problem: search space and request template.
        settings: strategy settings (dimension must match the problem).
        pool: evaluator pool.
        ledger_root: the store root holding run ledgers (a directory or a root object).
        max_wall_s: stop (resumably) after this many wall seconds.
        on_progress: called after every evaluation and every generation.
        meta: written once as the ledger's first record (type ``run``): what the run
            is (experiment, robot, task), for ``legbots runs`` and ``legbots best``.
    """

    def __init__(self, run_id: str, problem: Problem, settings: StrategySettings, pool: Pool,
                 ledger_root: LedgerRoot, max_wall_s: float | None = None,
                 on_progress: Callable[[Progress], None] | None = None,
                 meta: Mapping[str, Any] | None = None) -> None:
        if settings.dimension != problem.dimension:
            raise ValueError("strategy dimension does not match the problem")
        self.run_id, self.problem, self.settings, self.pool = run_id, problem, settings, pool
        self.root, self.max_wall_s, self.on_progress = ledger_root, max_wall_s, on_progress
        self._stop = False
        self.meta = dict(meta or {})
        self.progress = Progress(max_evaluations=settings.max_evaluations)
        self.rebuilt: str | None = None  # why the strategy was rebuilt from the ledger, if it was

    def stop(self) -> None:
        """Ask the loop to stop at the next generation boundary (resumable)."""
        self._stop = True

    def _restore(self) -> tuple[SearchStrategy, dict[str, EvalRecord]]:
        """The strategy from its last checkpoint, and the ledger's evaluations by memo key.

        Raises:
            LedgerCorrupt: the ledger's chain does not hold (nothing is resumed from it).
        """
        memo: dict[str, EvalRecord] = {}
        written: dict[str, dict[str, Any]] = {}  # memo key -> the ledger's evaluation
        generations = 0
        strategy = None
        if self.run_id in ledgers.runs(self.root):
            got = ledgers.verify(self.root, self.run_id)
            if got.fault is not None:
                raise LedgerCorrupt(self.run_id, got.fault)
            for r in got.records:
                if r.get("type") == "evaluation" and r.get("memo_key"):
                    memo[r["memo_key"]] = EvalRecord.from_ledger(r)
                    written[r["memo_key"]] = r
                generations += r.get("type") == "generation"
            strategy = self._checkpointed(got.records)
        strategy = strategy or strategies.new_strategy(self.settings)
        for key, rec in memo.items():
            self._track_best(rec, functools.partial(self._request_dict, written[key]))
        self.progress.generation = generations
        self.progress.evaluations = strategy.status.evaluations
        return strategy, memo

    def _checkpointed(self, records: tuple[dict[str, Any], ...]) -> SearchStrategy | None:
        """The strategy of the last checkpoint (see :func:`restore_strategy`)."""
        strategy, self.rebuilt = restore_strategy(self.root, self.run_id, self.settings,
                                                  self.problem, records)
        return strategy

    def _request_dict(self, rec: Mapping[str, Any]) -> dict[str, Any]:
        """The request of the ledger evaluation ``rec``, JSON-native (for viewers)."""
        return self.problem.request_of(rec).as_dict()

    def _track_best(self, rec: EvalRecord, request: Callable[[], dict[str, Any]]) -> None:
        """Count a failure; take ``rec`` (and its request, for viewers) if it is the best."""
        p = self.progress
        if rec.status is not Status.OK:
            p.failures += 1
            p.not_ok[rec.status.value] = p.not_ok.get(rec.status.value, 0) + 1
        if rec.told < p.best_score:
            p.best_score = rec.told
            p.best_terms = dict(rec.terms)
            p.best_candidate = rec.candidate_id
            p.best_request = request()

    # ------------------------------------------------------------- stepping
    # One run is driven by run(); several share one pool through these steps
    # (services.campaign.scheduler): open, then next_batch / collected / tell until
    # next_batch says None, then close. The order of asks, tells and ledger records is
    # the same either way, so a run's ledger does not depend on how it was driven.

    def open(self) -> None:
        """Restore the strategy and the ledger's evaluations; open the ledger (its ``run``
        record when new, a ``problem`` record).

        Raises:
            LedgerCorrupt: the ledger's chain does not hold.
            LedgerError: another process is writing this run.
        """
        self._t0 = time.monotonic()
        self._strategy, self._memo = self._restore()
        self._log = ledgers.LedgerWriter(self.root, self.run_id)
        log = self._log
        if log.seq == 0:  # a new ledger: what the run is, for `legbots runs` and `best`
            log.append("run", run_record(self.run_id, self.problem, self.meta))
        pr = self.problem  # what `legbots replay` needs to re-simulate an evaluation
        log.append("problem", {"robot": pr.robot, "task": pr.task, "duration_s": pr.duration_s,
                               "simulation": dict(pr.simulation), "seed": pr.seed,
                               **({"objectives": list(pr.objectives)} if pr.objectives
                                  else {})})

    @property
    def strategy(self) -> SearchStrategy:
        """The strategy (after :meth:`open`)."""
        return self._strategy

    @property
    def finished(self) -> bool:
        """The run was opened and its strategy has finished."""
        return hasattr(self, "_strategy") and self._strategy.finished

    def next_batch(self) -> list[EvalRequest] | None:
        """Ask the next generation: its requests not served by the ledger (possibly none:
        then :meth:`tell` at once), or None when the run ends (finished, stopped, out of
        wall time)."""
        strategy, p = self._strategy, self.progress
        if strategy.finished or self._stop:
            return None
        if self.max_wall_s is not None and time.monotonic() - self._t0 >= self.max_wall_s:
            return None
        cands = strategy.ask()
        self._generation = p.generation
        self._reqs = {c.id: self.problem.request(c) for c in cands}
        self._params = {cid: {**r.robot_values, **r.gait_values}
                        for cid, r in self._reqs.items()}
        self._results: dict[str, EvalRecord] = {}
        todo = []
        for cid, req in self._reqs.items():
            hit = self._memo.get(req.memo_key())
            if hit is not None:
                self._results[cid] = replace(hit, candidate_id=cid)
                p.reused += 1
            else:
                todo.append(req)
        return todo

    @property
    def complete(self) -> bool:
        """Every candidate of the generation asked has its record."""
        return len(self._results) == len(self._reqs)

    def collected(self, rec: EvalRecord) -> None:
        """Take one evaluation of the generation asked (logged as it arrives: a
        coordinator killed mid-generation loses nothing; JSON appears here, where the
        record is written down)."""
        p = self.progress
        if rec.candidate_id in self._results or rec.candidate_id not in self._reqs:
            return
        self._results[rec.candidate_id] = rec
        self._log.append("evaluation", rec.ledger_fields(self._generation,
                                                         self._params[rec.candidate_id]))
        if rec.memo_key:  # a worker's failure record has none
            self._memo[rec.memo_key] = rec
        p.last_worker = -1 if rec.worker is None else rec.worker
        if rec.robot_cache is not None:
            p.robot_lookups += 1
            p.robot_hits += rec.robot_cache == "hit"
        p.new_evaluations += 1
        p.evaluations += 1
        self._track_best(rec, self._reqs[rec.candidate_id].as_dict)
        p.elapsed_s = time.monotonic() - self._t0
        if self.on_progress is not None:
            self.on_progress(p)

    def worker_event(self, event: dict[str, Any]) -> None:
        """Record a worker event: deaths and retries are facts of the run, not of the
        evaluations (records of their own, so evaluation records match a fault-free run)."""
        self._log.append("worker", {**event, "generation": self._generation})

    def tell(self) -> None:
        """Tell the complete generation, record its statistics and checkpoint."""
        strategy, p = self._strategy, self.progress
        values = {cid: self._results[cid].told for cid in self._reqs}
        strategy.tell({cid: self.problem.told(self._results[cid]) for cid in self._reqs})
        st = strategy.status
        p.generation += 1
        p.run, p.regime, p.popsize, p.sigma = st.run, str(st.regime), st.popsize, st.sigma
        p.evaluations = st.evaluations
        p.elapsed_s = time.monotonic() - self._t0
        p.finished = st.finished
        self._log.generation(p.generation, {
            "run": st.run, "regime": str(st.regime), "popsize": st.popsize,
            "sigma": st.sigma, "flat": st.flat, "sigma_boost": st.sigma_boost,
            "evaluations": st.evaluations, "best_f": st.best_f,
            "generation_best": min(values.values()),
            "generation_median": float(np.median(list(values.values())))})
        self._log.checkpoint("strategy", strategy.checkpoint())
        self.pool.set_best(p.best_score)
        if self.on_progress is not None:
            self.on_progress(p)

    def close(self, ended: bool = True) -> SearchStrategy:
        """Close the ledger, with a ``finished`` record if the strategy finished and the run
        ``ended`` (not interrupted); returns the strategy."""
        try:
            strategy, p = self._strategy, self.progress
            if ended and strategy.finished:
                st = strategy.status
                self._log.append("finished", {"evaluations": st.evaluations,
                                              "best_f": st.best_f,
                                              "best_candidate": p.best_candidate})
        finally:
            self._log.close()
        return self._strategy

    def run(self) -> SearchStrategy:
        """Run until the strategy finishes, the budget is used or ``stop()`` is called."""
        self.open()
        ended = False
        try:
            while (todo := self.next_batch()) is not None:
                if todo:
                    self.pool.run(todo, on_result=self.collected, on_event=self.worker_event)
                self.tell()
            ended = True
        finally:
            self.close(ended)
        return self._strategy
