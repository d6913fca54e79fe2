"""Several runs on one evaluator pool: one coordinator per run, a fair share of the workers.

:class:`RunScheduler` is the pool's :class:`~services.actors.Feed` over the runs'
coordinators (each stepped through ``open``, ``next_batch``, ``collected``, ``tell``,
``close``: see :class:`services.coordinator.Coordinator`). Whenever a worker is free
the pool takes the next job from the runs in turn, round-robin over the runs that have
candidates waiting, so no run waits behind another's generation and every worker is
busy while candidates outnumber them. When a run's generation is complete its
coordinator tells it at once and asks the next, whose candidates join the queue.

Each run's coordinator asks, tells and records exactly what it would alone: the
candidates and the values told depend only on the run's experiment (evaluations are
deterministic), so a run's result is the same alone or in a campaign; only the order
of the evaluation records in its ledger (completion order) may differ, as it does
between two runs alone.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from services.actors import Job
from services.coordinator import Coordinator
from services.evaluation import EvalRecord, EvalRequest


class PoolShare:
    """What one coordinator of a campaign sees of the shared pool (the ``Pool`` protocol:
    its best score goes to the pool's metric under its run; evaluations go through the
    scheduler, never through ``run``)."""

    def __init__(self, set_best: Callable[[float, str], None], run_id: str) -> None:
        self._set_best, self.run_id = set_best, run_id

    def run(self, requests: list[EvalRequest],
            on_result: Callable[[EvalRecord], None] | None = None,
            on_event: Callable[[dict[str, Any]], None] | None = None
            ) -> dict[str, EvalRecord]:
        """Not used: the scheduler feeds the pool."""
        raise RuntimeError("a campaign's coordinator is driven by its RunScheduler")

    def set_best(self, score: float) -> None:
        """Publish the run's best score."""
        self._set_best(score, self.run_id)


class RunScheduler:
    """The feed of a shared pool over several coordinators (see the module docstring).

    Args:
        coordinators: one per run (distinct run ids), not opened yet.
        streamed: the run ids whose evaluations publish live frames.
        timeouts: run id -> the wall time one of its evaluations may take, s (missing or
            None: the pool's).

    Attributes:
        ended: run ids whose coordinator has no more to ask, in the order they ended.
    """

    def __init__(self, coordinators: Iterable[Coordinator],
                 streamed: Iterable[str] = (),
                 timeouts: Mapping[str, float | None] | None = None) -> None:
        self.coords = {c.run_id: c for c in coordinators}
        self.streamed = set(streamed)
        self.timeouts = dict(timeouts or {})
        self.queues: dict[str, deque[Job]] = {rid: deque() for rid in self.coords}
        self.order = list(self.coords)
        self._turn = 0
        self.active: set[str] = set()
        self.opened: list[Coordinator] = []
        self.ended: list[str] = []

    def start(self) -> None:
        """Open every coordinator and queue each run's first generation.

        Raises:
            LedgerCorrupt, LedgerError: from a coordinator's ``open`` (those opened
                already are in :attr:`opened`, for :meth:`close`).
        """
        for c in self.coords.values():
            c.open()
            self.opened.append(c)
            self.active.add(c.run_id)
        for c in self.coords.values():
            self._advance(c)

    def _advance(self, c: Coordinator) -> None:
        """Ask ``c`` for generations until one needs evaluating, or the run ends."""
        while True:
            todo = c.next_batch()
            if todo is None:
                self.active.discard(c.run_id)
                self.ended.append(c.run_id)
                return
            if todo:
                stream, limit = c.run_id in self.streamed, self.timeouts.get(c.run_id)
                self.queues[c.run_id].extend(Job(c.run_id, r, stream, limit) for r in todo)
                return
            c.tell()  # the ledger served the whole generation

    def pending(self) -> int:
        """Jobs waiting for a worker."""
        return sum(len(q) for q in self.queues.values())

    # ---------------------------------------------------------------- Feed
    def take(self) -> Job | None:
        """The next job of the next run, in turn, that has one waiting."""
        n = len(self.order)
        for i in range(n):
            rid = self.order[(self._turn + i) % n]
            q = self.queues[rid]
            if q:
                self._turn = (self._turn + i + 1) % n
                return q.popleft()
        return None

    def give_back(self, job: Job) -> None:
        """Behind the run's other waiting jobs."""
        self.queues[job.tag].append(job)

    def done(self, job: Job, rec: EvalRecord) -> None:
        """The run's coordinator takes the record; a complete generation is told and the
        next one queued."""
        c = self.coords[job.tag]
        c.collected(rec)
        if c.complete:
            c.tell()
            self._advance(c)

    def event(self, run: str | None, ev: dict[str, Any]) -> None:
        """A worker event goes to the ledger of the run concerned (none: not recorded)."""
        if run in self.coords:
            self.coords[run].worker_event(ev)

    def finished(self) -> bool:
        """Every run has ended."""
        return not self.active

    def close(self, ended: bool) -> None:
        """Close every opened coordinator (``ended``: not interrupted)."""
        errors = []
        for c in self.opened:
            try:
                c.close(ended and c.run_id in self.ended)
            except Exception as e:  # close the others before raising
                errors.append(e)
        self.opened = []
        if errors:
            raise errors[0]
