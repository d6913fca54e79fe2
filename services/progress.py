"""The live progress display of a local run (rich)."""

from __future__ import annotations

import math

from rich.console import Group
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from services.coordinator import Progress as RunProgress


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
        best = f"{p.best_score:.5g}" if math.isfinite(p.best_score) else "—"
        terms = p.best_terms
        detail = ""
        if "x_mm" in terms:
            detail = (f"  (x {terms['x_mm']:.0f} mm, {terms.get('speed_mm_s', 0):.0f} mm/s, "
                      f"energy {terms.get('energy_nms', 0):.2f} N·m·s)")
        elif "reached" in terms:
            detail = f"  ({terms['reached']:.0f}/4 checkpoints)"
        hit_rate = p.robot_hits / p.robot_lookups if p.robot_lookups else 0.0
        t.add_row("generation", f"{p.generation}  run {p.run} ({p.regime}, λ={p.popsize})")
        t.add_row("best score", best + detail)
        t.add_row("σ", f"{p.sigma:.4g}")
        t.add_row("rate", f"{p.evals_per_s:.2f} evaluations/s, ETA {_fmt_eta(p.eta_s)}")
        t.add_row("cache", f"{hit_rate:.0%} robot hits, {p.reused} reused from the ledger, "
                           f"{p.failures} not ok{_by_status(p.not_ok)}")
        return Group(self.bar, t)
