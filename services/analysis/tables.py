"""Run ledgers into tables: pure functions, no plotting, no files (DESIGN, Analysis).

Every figure of ``legbots analyze`` draws one :class:`DataTable` and the report writes
that same table as the figure's CSV, so the data files hold exactly the numbers drawn.
Scores are the ledger's; the physical quantities are the ledger's terms (distance mm,
speed mm/s, energy N·m·s, contact impulse N·s, waypoints); normalized parameters are
(value − min) / (max − min) over the parameter's full range (the robot file's for the
morphology, :func:`legbots_core.gait.gait_space` for the gait), whatever narrower box
the experiment searched.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from components import corpus
from legbots_core.errors import LegbotsError
from legbots_core.gait import gait_space
from services.analysis import timing
from services.quantities import COLUMNS, headline
from services.runs import Front, RunSummary

STATUSES = ("ok", "unstable", "infeasible", "timeout", "failed")


@dataclass(frozen=True)
class DataTable:
    """Named columns and rows (numbers, strings or None), as a CSV file holds them.

    Attributes:
        name: file stem (``convergence``).
        columns: column names, units in the names (``x_mm``, ``energy_nms``).
        rows: one tuple per row, as long as ``columns``.
    """

    name: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    def column(self, name: str) -> list[Any]:
        """The values of column ``name``."""
        i = self.columns.index(name)
        return [r[i] for r in self.rows]

    def floats(self, name: str) -> list[float]:
        """Column ``name`` as floats (None and text as NaN)."""
        return [float(v) if isinstance(v, int | float) else math.nan for v in self.column(name)]

    def write_csv(self, path: Path) -> Path:
        """Write the table (floats with repr precision: the ledger's numbers exactly)."""
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow(["" if v is None else repr(v) if isinstance(v, float) else v
                            for v in r])
        return path


@dataclass(frozen=True)
class RunInfo:
    """What the analysis needs to know about a run besides its records.

    Attributes:
        summary: the run's summary (records included).
        robot: corpus id or robot file.
        task: task name (walk, walk-energy, checkpoints, checkpoints-energy).
        low_frequency: the stride frequency is fixed by the experiment.
        ranges: parameter -> (min, max) of its full range.
        robot_params: names of the morphology parameters.
        defaults: every parameter's value when the run did not record it (fixed by the
            experiment, the robot's own default gait, the controller's default).
    """

    summary: RunSummary
    robot: str
    task: str
    low_frequency: bool
    ranges: Mapping[str, tuple[float, float]]
    robot_params: tuple[str, ...]
    defaults: Mapping[str, float]

    @property
    def run_id(self) -> str:
        """The run's id."""
        return self.summary.run_id

    @property
    def n_legs(self) -> int:
        """Legs of the robot (from its phases p2..pn)."""
        ks = [int(k[1:]) for k in self.ranges if k[:1] == "p" and k[1:].isdigit()]
        return max(ks, default=1)

    def value(self, rec: Mapping[str, Any] | None, name: str) -> float | None:
        """Parameter ``name`` of evaluation ``rec`` (recorded, else the run's default)."""
        params = (rec or {}).get("params") or {}
        v = params.get(name, self.defaults.get(name))
        return float(v) if isinstance(v, int | float) else None

    def normalized(self, rec: Mapping[str, Any], names: Sequence[str]) -> list[float | None]:
        """``names`` of ``rec`` normalized to [0, 1] over their full ranges."""
        out: list[float | None] = []
        for n in names:
            v, (lo, hi) = self.value(rec, n), self.ranges.get(n, (0.0, 1.0))
            out.append(None if v is None or hi <= lo else (v - lo) / (hi - lo))
        return out

    def searched(self) -> list[str]:
        """The parameters the run's evaluations record, in their order."""
        first = next((r for r in self.summary.evals if r.get("params")), {})
        return [k for k in first.get("params", {}) if k in self.ranges]


def run_info(s: RunSummary) -> RunInfo:
    """Classify a run from its ``run`` record and read its parameter ranges.

    Raises:
        LegbotsError: the run's robot cannot be loaded (a robot file that moved).
    """
    exp = s.meta.get("experiment") or {}
    robot = str(s.meta.get("robot") or (exp.get("robot") or {}).get("id") or "?")
    task = str(s.meta.get("task") or (exp.get("task") or {}).get("name") or "walk")
    gait_fixed = dict((exp.get("gait") or {}).get("fixed") or {})
    robot_fixed = dict((exp.get("robot") or {}).get("fixed") or {})
    try:
        spec = corpus.load(robot)
    except LegbotsError as e:
        raise LegbotsError(f"run {s.run_id}: its robot {robot!r} cannot be loaded: {e}") from e
    names = [k for k in (s.evals[0].get("params") or {}) if k[:1] == "p" and k[1:].isdigit()] \
        if s.evals else []
    phase_names = [*names, *(k for k in (*gait_fixed, *spec.gait) if k[:1] == "p"
                             and k[1:].isdigit())]
    n_legs = max([int(k[1:]) for k in phase_names] + [2])
    space = gait_space(n_legs, checkpoints=task.startswith("checkpoints"))
    ranges = {p.name: (float(p.min), float(p.max)) for p in spec.params}
    ranges.update({p.name: (p.min, p.max) for p in space.specs})
    defaults: dict[str, float] = {**space.defaults(), **dict(spec.gait),
                                  **{p.name: float(p.default) for p in spec.params},
                                  **robot_fixed, **gait_fixed}
    return RunInfo(s, robot, task, "freq" in gait_fixed, ranges,
                   tuple(p.name for p in spec.params), defaults)


def _figures(rec: Mapping[str, Any] | None) -> list[float | None]:
    terms = (rec or {}).get("terms") or {}
    ok = (rec or {}).get("status") == "ok"
    return [float(terms[k]) if ok and isinstance(terms.get(k), int | float) else None
            for k, _, _ in COLUMNS]


def evaluations(info: RunInfo) -> DataTable:
    """Every evaluation in ledger order with the best so far (score and the task's
    headline quantity) and its physical figures."""
    s = info.summary
    label = "waypoints_reached" if info.task.startswith("checkpoints") else "x_mm"
    rows, best = [], None
    for k, r in enumerate(s.evals, start=1):
        score = r.get("score") if isinstance(r.get("score"), int | float) else None
        if score is not None and math.isfinite(score) and (best is None
                                                          or score < best["score"]):
            best = r
        h = headline((best or {}).get("terms") or {})[2] if best and best.get(
            "status") == "ok" else None
        rows.append((k, r.get("candidate_id"), r.get("generation"), r.get("status"), score,
                     None if best is None else best["score"], h, *_figures(r)))
    return DataTable("evaluations", ("evaluation", "candidate_id", "generation", "status",
                                     "score", "best_so_far_score", f"best_so_far_{label}",
                                     *(k for k, _, _ in COLUMNS)), tuple(rows))


def generations(info: RunInfo) -> DataTable:
    """One row per told generation: restart (``run``), regime, λ, σ, cumulative
    evaluations, best so far, the generation's best and median score, and the number of
    evaluations of each status."""
    s = info.summary
    counts: dict[int, dict[str, int]] = {}
    for r in s.evals:
        c = counts.setdefault(int(r.get("generation") or 0), {})
        st = str(r.get("status"))
        c[st] = c.get(st, 0) + 1
    rows = []
    for k, g in enumerate(s.history):
        c = counts.get(k, {})
        n = sum(c.values())
        rows.append((k + 1, g.get("evaluations"), g.get("run"), g.get("regime"),
                     g.get("popsize"), g.get("sigma"), g.get("best_f"),
                     g.get("generation_best"), g.get("generation_median"),
                     *(c.get(st, 0) for st in STATUSES),
                     (n - c.get("ok", 0)) / n if n else None))
    return DataTable("generations", ("generation", "evaluations", "restart", "regime",
                                     "popsize", "sigma", "best_so_far_score",
                                     "generation_best_score", "generation_median_score",
                                     *(f"n_{st}" for st in STATUSES), "failure_rate"),
                     tuple(rows))


def best_per_generation(info: RunInfo) -> DataTable:
    """The normalized parameters of each generation's best evaluation."""
    names = info.searched()
    by_gen: dict[int, dict[str, Any]] = {}
    for r in info.summary.evals:
        g = int(r.get("generation") or 0)
        sc = r.get("score")
        if isinstance(sc, int | float) and math.isfinite(sc) and (
                g not in by_gen or sc < by_gen[g]["score"]):
            by_gen[g] = r
    rows = tuple((g + 1, r.get("candidate_id"), r.get("score"), *info.normalized(r, names))
                 for g, r in sorted(by_gen.items()))
    return DataTable("best_parameters", ("generation", "candidate_id", "score", *names), rows)


def worker_time(info: RunInfo) -> tuple[DataTable, DataTable]:
    """Where the run's worker time went (services.analysis.timing): the parts of the
    evaluators' calls (seconds and share) and the time by status (count, median, p90,
    total, share); both empty for a ledger without timings."""
    wt = timing.worker_time(info.summary.evals)
    parts: tuple[tuple[Any, ...], ...] = () if wt is None else tuple(
        (k, wt["seconds"][k], wt["shares"][k]) for k in timing.PARTS)
    statuses = () if wt is None else tuple(
        (k, b["count"], b["median_s"], b["p90_s"], b["total_s"], b["share"])
        for k, b in wt["by_status"].items())
    return (DataTable("worker_parts", ("part", "seconds", "share"), parts),
            DataTable("worker_by_status", ("status", "evaluations", "median_s", "p90_s",
                                           "total_s", "share"), statuses))


def top_evaluations(info: RunInfo, n: int = 20) -> DataTable:
    """The ``n`` best evaluations (rank 1 the best) with normalized parameters."""
    names = info.searched()
    scored = [r for r in info.summary.evals if isinstance(r.get("score"), int | float)
              and math.isfinite(r["score"])]
    top = sorted(scored, key=lambda r: r["score"])[:n]
    rows = tuple((k, r.get("candidate_id"), r.get("status"), r["score"],
                  *info.normalized(r, names)) for k, r in enumerate(top, start=1))
    return DataTable("top_evaluations", ("rank", "candidate_id", "status", "score", *names),
                     rows)


def robot_size(info: RunInfo, rec: Mapping[str, Any]) -> float | None:
    """Σ of the robot's morphology parameters, mm (recorded, else the run's value): the
    robot size of claim 5."""
    vals = [info.value(rec, n) for n in info.robot_params]
    return None if not vals or None in vals else float(sum(vals))  # type: ignore[arg-type]


def pareto_table(info: RunInfo, f: Front) -> DataTable:
    """Every ok evaluation of a multi-objective run with its objectives (each in its unit
    and sense), whether it is on the Pareto front, and its robot size (mm).

    Columns: candidate_id, one per objective (its name), on_front (1 or 0), robot_size_mm,
    score; rows in ledger order. ``f``: the run's :func:`~services.runs.front`.
    """
    on = {id(r) for r, _ in f.points}
    rows = tuple((r.get("candidate_id"), *vals, int(id(r) in on), robot_size(info, r),
                  r.get("score")) for r, vals in f.evaluated)
    return DataTable("pareto_front", ("candidate_id", *(o.name for o in f.objectives),
                                      "on_front", "robot_size_mm", "score"), rows)
