"""The progress of a local run: a live display on a terminal (rich), plain lines otherwise.

Both show the best in the task's physical units first (services.quantities) and the
minimized score beside it.
"""

from __future__ import annotations

import math
from typing import Any

from rich.console import Group
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from legbots_core.scores import OK_SCORE_BOUND
from services.coordinator import Progress as RunProgress
from services.quantities import fmt_score, physical


def _fmt_eta(eta: float | None) -> str:
    if eta is None or not math.isfinite(eta):
        return "—"
    m, s = divmod(int(eta), 60)
    return f"{m}m{s:02d}s"


def _by_status(counts: dict[str, int]) -> str:
    """`` (3 infeasible, 1 unstable)``: failures by status, most frequent first."""
    if not counts:
        return ""
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return " (" + ", ".join(f"{n} {status}" for status, n in ranked) + ")"


class Display:
    """A progress bar over the evaluation budget and a table of the run's state."""

    def __init__(self, run_id: str, total: int | None) -> None:
        self.run_id = run_id
        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                            TextColumn("{task.completed}/{task.total} evaluations"),
                            TimeElapsedColumn())
        self.task = self.bar.add_task(run_id, total=total)
        self.state = RunProgress()

    def update(self, p: RunProgress) -> None:
        """Take the coordinator's latest progress."""
        self.state = p
        self.bar.update(self.task, completed=p.evaluations)

    def __rich__(self) -> Group:
        p = self.state
        t = Table.grid(padding=(0, 2))
        t.add_column(style="dim")
        t.add_column()
        best = best_line(p)
        hit_rate = p.robot_hits / p.robot_lookups if p.robot_lookups else 0.0
        t.add_row("generation", f"{p.generation}  run {p.run} ({p.regime}, λ={p.popsize})")
        t.add_row("best", best)
        t.add_row("σ", f"{p.sigma:.4g}")
        t.add_row("rate", f"{p.evals_per_s:.2f} evaluations/s, ETA {_fmt_eta(p.eta_s)}")
        t.add_row("cache", f"{hit_rate:.0%} robot hits, {p.reused} reused from the ledger, "
                           f"{p.failures} not ok{_by_status(p.not_ok)}")
        return Group(self.bar, t)


def best_line(p: RunProgress) -> str:
    """``x 2359 mm, 393 mm/s, E 3.26 N·m·s, C 0.25 N·s (score 7.0652e-05)``, or — ."""
    if not math.isfinite(p.best_score):
        return "—"
    if p.best_score >= OK_SCORE_BOUND:  # a penalty: no evaluation was ok yet
        return f"no ok evaluation yet (score {fmt_score(p.best_score)})"
    figures = physical(p.best_terms)
    return f"{figures} (score {fmt_score(p.best_score)})"


class PlainProgress:
    """Progress as plain lines, for a stdout that is not a terminal (a log, a pipe, CI).

    One line per generation told::

        tiny-…: generation 3 (run 0 default, λ 4, σ 0.21): 13/15 evaluations, best x 12 mm,
        40 mm/s, E 0.41 N·m·s, C 0.00 N·s (score 0.0021), 2 not ok (2 infeasible), 1.3/s

    Args:
        run_id: the run.
        total: the evaluation budget (None: none).
        echo: where lines go (``print`` with flush by default).
    """

    def __init__(self, run_id: str, total: int | None, echo: Any = None) -> None:
        self.run_id, self.total = run_id, total
        self.echo = echo or (lambda line: print(line, flush=True))
        self._generation = 0

    def update(self, p: RunProgress) -> None:
        """Take the coordinator's latest progress; print a line when a generation is told."""
        if p.generation == self._generation:
            return
        self._generation = p.generation
        budget = f"/{self.total}" if self.total is not None else ""
        failures = f", {p.failures} not ok{_by_status(p.not_ok)}" if p.failures else ""
        self.echo(f"{self.run_id}: generation {p.generation} (run {p.run} {p.regime}, "
                  f"λ {p.popsize}, σ {p.sigma:.3g}): {p.evaluations}{budget} evaluations, best "
                  f"{best_line(p)}{failures}, {p.evals_per_s:.2f} evaluations/s")
