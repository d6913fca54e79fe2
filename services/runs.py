"""Run summaries read from the ledgers (for ``legbots runs``, ``status``, ``best``)."""

from __future__ import annotations

import fcntl
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from store import ledger as ledgers


@dataclass(frozen=True)
class RunSummary:
    """One run as its ledger tells it.

    Attributes:
        run_id: the run's id.
        status: ``finished``, ``running`` (its writer holds the lock) or ``stopped``
            (resumable: submit the same experiment again).
        evaluations: evaluations recorded.
        generations: generations told.
        best: the best evaluation record, or None.
        meta: the run's first record (experiment, robot, task).
        failures: evaluations whose status was not ok.
    """

    run_id: str
    status: str
    evaluations: int
    generations: int
    best: dict[str, Any] | None
    meta: dict[str, Any] = field(default_factory=dict)
    failures: int = 0
    history: tuple[dict[str, Any], ...] = ()


def run_status(root: Path, run_id: str) -> str:
    """``running`` while a writer holds the run's ledger lock, else ``idle``."""
    return "running" if _running(root, run_id) else "idle"


def _running(root: Path, run_id: str) -> bool:
    lock = ledgers.run_dir(root, run_id) / "lock"
    if not lock.exists():
        return False
    with open(lock, "a+b") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
    return False


def summarize(root: Path, run_id: str) -> RunSummary:
    """Read one run's ledger.

    Raises:
        LedgerError: no such run.
    """
    recs = ledgers.read(root, run_id).records
    evals = [r for r in recs if r.get("type") == "evaluation"]
    gens = [r for r in recs if r.get("type") == "generation"]
    meta = next((r for r in recs if r.get("type") == "run"), None) \
        or next((r for r in recs if r.get("type") == "problem"), {})
    finished = any(r.get("type") == "finished" for r in recs)
    scored = [r for r in evals if isinstance(r.get("score"), int | float)
              and math.isfinite(r["score"])]
    best = min(scored, key=lambda r: r["score"]) if scored else None
    status = "finished" if finished else "running" if _running(root, run_id) else "stopped"
    return RunSummary(run_id, status, len(evals), len(gens), best, meta,
                      sum(1 for r in evals if r.get("status") != "ok"),
                      tuple(g.get("stats", {}) for g in gens))


def all_runs(root: Path) -> list[RunSummary]:
    """Every run under ``root``."""
    return [summarize(root, r) for r in ledgers.runs(root)]
