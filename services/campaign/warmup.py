"""Compile the first generation of each new run while Ray starts (docs/sim-speed.md).

A run's first ask is a pure function of its experiment (the strategy is seeded from it),
so the driver knows the first generation's morphologies before a worker exists. Ray's
start and the actors' (about 5 s on 2 cores, in which Ray's processes use about two
thirds of the cores' time: docs/sim-speed.md) would otherwise be followed by every
worker compiling its first candidates, and the first generation, which compiles the
servos and brackets too in a new store, is the dearest to compile of a run (about a
quarter of the quick start's compile time).

:class:`Warmup` compiles them in a background thread of the driver, from the start of
:func:`services.campaign.execute.submit_local` until the pool begins to serve; a worker
then finds the robot in the store (one record read instead of a compile). It compiles as a
worker does (:class:`services.evaluation.WorkerContext`: the same ``compile_cached``, the
same store, numpy's BLAS on one thread), so each artifact is the one a worker would have
written, byte for byte, and no score depends on whether it ran.

It takes each generation from its end (the pool hands jobs out from the front), so the two
rarely compile the same robot; when they do, the store keeps one of two equal artifacts.
Resumed runs are not warmed: their next generation depends on the ledger, and their robots
so far are in the store already. A robot that does not compile is left to its worker,
which records the failure as the evaluation's status.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass

from legbots_core.errors import LegbotsError
from legbots_core.strategy import registry as strategies
from services.campaign.prepare import Prepared
from services.evaluation import EvalRequest, WorkerContext

log = logging.getLogger("legbots.warmup")


def first_requests(todo: Sequence[Prepared]) -> list[EvalRequest]:
    """The first generation's requests of every new run of ``todo``, the runs in order,
    each generation back to front; one per distinct robot."""
    out: list[EvalRequest] = []
    seen: set[tuple[str, tuple[tuple[str, float], ...]]] = set()
    for pr in todo:
        if pr.resumed:
            continue
        problem = pr.problem
        for c in reversed(strategies.new_strategy(pr.settings).ask()):
            req = problem.request(c)
            key = (req.robot, tuple(sorted(req.robot_values.items())))
            if key not in seen:
                seen.add(key)
                out.append(req)
    return out


@dataclass
class WarmupStats:
    """What a warm-up did: robots compiled (or found in the store), of those asked."""

    compiled: int = 0
    asked: int = 0


class Warmup:
    """Asks :func:`first_requests` and compiles them into the runs' store until :meth:`stop`.

    Args:
        todo: the prepared runs (one store: :func:`~services.campaign.execute.submit_local`
            checks that before).
    """

    def __init__(self, todo: Sequence[Prepared]) -> None:
        self.todo = list(todo)
        self.stats = WarmupStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.run, name="legbots-warmup", daemon=True)

    def start(self) -> Warmup:
        """Begin asking and compiling in the background (nothing to do: no thread)."""
        if any(not pr.resumed for pr in self.todo):
            self._thread.start()
        return self

    @property
    def running(self) -> bool:
        """The background thread is still asking or compiling."""
        return self._thread.is_alive()

    def stop(self) -> WarmupStats:
        """Stop after the robot being compiled, wait for it, and say what was done."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        return self.stats

    def run(self) -> WarmupStats:
        """Ask and compile, until done or stopped (the thread's work; in the caller's
        thread when called directly). The optimizer's import and first ask are off the
        start-up's path too."""
        try:
            requests = first_requests(self.todo)
            self.stats.asked = len(requests)
            ctx = WorkerContext(self.todo[0].root.url, max_robots=1)
            for req in requests:
                if self._stop.is_set():
                    break
                try:
                    ctx.robot(req.robot, req.robot_values)
                except LegbotsError:  # its worker records the failure as its status
                    continue
                self.stats.compiled += 1
        except Exception:  # an optimisation only: the workers compile what is left
            log.warning("warm-up stopped: compiling the first generation failed",
                        exc_info=True)
        return self.stats
