"""The paper's §6 results as claims with measured numbers and a verdict (pure).

Each claim reads the best evaluation of every run of a campaign (docs/facts.md,
Results to reproduce) and answers ``reproduced``, ``not reproduced`` or ``too few
runs`` (the campaign lacks the runs the comparison needs: never a crash). The
thresholds are written in each claim's ``rule`` so a reader can disagree with them.

1. Quadruped phases (p2, p3, p4) lie on an ellipsoid: PCA explains 65 % and 32 % of
   their variance (flat: the first two components together 97 %), trot in the middle.
2. The raised locus lX lies mostly in [0, 0.5].
3. A fixed low stride frequency gives higher postures z.
4. Checkpoint robots aim slower: freq·dx below the walk's.
5. Energy in the score gives smaller robots (sum of the morphology parameters, mm).
6. Every robot walks and reaches every checkpoint.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.analysis.tables import DataTable, RunInfo
from services.analysis.tables import robot_size as tables_robot_size
from services.quantities import WALK_MAX_IMPULSE_NS, WALK_MIN_MM, reaches_all, walks

REPRODUCED, NOT_REPRODUCED, TOO_FEW = "reproduced", "not reproduced", "too few runs"
CORPUS_SIZE = 22
TROT = (0.5, 0.0, 0.5)
"""(p2, p3, p4) of a trot: diagonal legs together (legs counter-clockwise from front-left)."""


@dataclass(frozen=True)
class Claim:
    """One §6 result as measured on a campaign.

    Attributes:
        key: file stem of its figure and CSV (``claim1_phases``).
        title: what is compared.
        paper: the paper's claim.
        rule: how the verdict is decided from the numbers.
        measured: the measured numbers, in words.
        verdict: reproduced, not reproduced or too few runs.
        table: the data behind the figure.
        extra: numbers the figure draws besides the table (the fitted ellipsoid).
    """

    key: str
    title: str
    paper: str
    rule: str
    measured: str
    verdict: str
    table: DataTable
    extra: dict[str, Any] = field(default_factory=dict)


def _ok_best(info: RunInfo) -> dict[str, Any] | None:
    b = info.summary.best
    return b if b is not None and b.get("status") == "ok" else None


def _family(task: str) -> str:
    return "checkpoints" if task.startswith("checkpoints") else "walk"


def phases(runs: Sequence[RunInfo], min_runs: int = 6) -> Claim:
    """Claim 1: the quadrupeds' optimized phases on an ellipsoid (PCA)."""
    rows = []
    for r in runs:
        b = _ok_best(r)
        if b is None or r.n_legs != 4:
            continue
        p = [r.value(b, k) for k in ("p2", "p3", "p4")]
        if all(v is not None for v in p):
            rows.append((r.run_id, r.robot, r.task, *p))
    table = DataTable("claim1_phases", ("run", "robot", "task", "p2", "p3", "p4"), tuple(rows))
    paper = ("optimized quadruped phases (p2, p3, p4) lie on an ellipsoid: PCA explains 65 % "
             "and 32 % of their variance; the trot sits in the middle, walk and cross walk "
             "on the sides")
    rule = (f"at least {min_runs} quadruped runs; reproduced when the first two components "
            "explain ≥ 90 % together and the trot (0.5, 0, 0.5) lies within 1.5 standard "
            "deviations of the centre along the first")
    if len(rows) < min_runs:
        return Claim(table.name, "quadruped phases", paper, rule,
                     f"{len(rows)} quadruped run(s) with an ok best", TOO_FEW, table)
    x = np.array([r[3:] for r in rows], dtype=np.float64)
    centre = x.mean(axis=0)
    cov = np.cov(x.T)
    w, v = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    w, v = np.clip(w[order], 0.0, None), v[:, order]
    ratio = w / w.sum() if w.sum() > 0 else np.zeros(3)
    trot_z = float(abs((np.array(TROT) - centre) @ v[:, 0]) / math.sqrt(w[0])) if w[0] > 0 \
        else math.inf
    ok = ratio[0] + ratio[1] >= 0.9 and trot_z <= 1.5
    from_trot = float(np.median(np.linalg.norm(x - np.array(TROT), axis=1)))
    started = sum(1 for r in runs if r.n_legs == 4 and _ok_best(r) is not None
                  and ((r.summary.meta.get("experiment") or {}).get("optimizer") or {}).get(
                      "x0", "defaults") == "defaults")
    measured = (f"{len(rows)} quadruped runs: PCA explains {100 * ratio[0]:.0f} %, "
                f"{100 * ratio[1]:.0f} % and {100 * ratio[2]:.0f} %; the trot is "
                f"{trot_z:.2f} standard deviations from the centre along the first component; "
                f"the bests lie a median {from_trot:.2f} from the trot, and {started} of the "
                "runs started from their default gait (x0 = defaults)")
    return Claim(table.name, "quadruped phases", paper, rule, measured,
                 REPRODUCED if ok else NOT_REPRODUCED, table,
                 {"centre": centre.tolist(), "axes": v.T.tolist(),
                  "radii": (2.0 * np.sqrt(w)).tolist(), "explained": ratio.tolist()})


def locus_x(runs: Sequence[RunInfo], min_runs: int = 5) -> Claim:
    """Claim 2: lX mostly in [0, 0.5]."""
    rows = [(r.run_id, r.robot, r.task, lx) for r in runs
            if (b := _ok_best(r)) is not None and (lx := r.value(b, "lX")) is not None]
    table = DataTable("claim2_locus_x", ("run", "robot", "task", "lX"), tuple(rows))
    paper, rule = ("the raised locus X of the optimized gaits is mostly in [0, 0.5]",
                   f"at least {min_runs} runs; reproduced when more than half of the bests "
                   "have lX in [0, 0.5]")
    if len(rows) < min_runs:
        return Claim(table.name, "locus X", paper, rule, f"{len(rows)} run(s) with an ok best",
                     TOO_FEW, table)
    inside = sum(1 for *_, lx in rows if 0.0 <= lx <= 0.5)
    measured = f"{inside} of {len(rows)} bests ({100 * inside / len(rows):.0f} %) in [0, 0.5]"
    return Claim(table.name, "locus X", paper, rule, measured,
                 REPRODUCED if inside > len(rows) / 2 else NOT_REPRODUCED, table)


def _pairs(runs: Sequence[RunInfo], a: Any, b: Any, key: Any) -> list[tuple[RunInfo, RunInfo]]:
    """Runs matched by ``key``: (one satisfying ``a``, one satisfying ``b``), both with an
    ok best."""
    left = {key(r): r for r in runs if a(r) and _ok_best(r) is not None}
    right = {key(r): r for r in runs if b(r) and _ok_best(r) is not None}
    return [(left[k], right[k]) for k in sorted(left) if k in right]


def _paired(key: str, title: str, paper: str, name_a: str, name_b: str, unit: str,
            pairs: list[tuple[RunInfo, RunInfo]], value: Any, expect: int,
            min_pairs: int) -> Claim:
    """A paired comparison: ``expect`` = +1 when b should be above a, −1 below."""
    rows = []
    for ra, rb in pairs:
        va, vb = value(ra, _ok_best(ra)), value(rb, _ok_best(rb))
        if va is not None and vb is not None:
            rows.append((ra.robot, ra.run_id, rb.run_id, va, vb, vb - va))
    table = DataTable(key, ("robot", f"run_{name_a}", f"run_{name_b}", f"{name_a}_{unit}",
                            f"{name_b}_{unit}", f"difference_{unit}"), tuple(rows))
    word = "above" if expect > 0 else "below"
    rule = (f"at least {min_pairs} robots with both runs; reproduced when {name_b} is {word} "
            f"{name_a} for more than half of them and the median difference has that sign")
    robots = len({r[0] for r in rows})
    if robots < min_pairs:
        return Claim(key, title, paper, rule, f"{robots} robot(s) with both runs "
                     f"({len(rows)} pair(s))", TOO_FEW, table)
    diffs = [d for *_, d in rows]
    agree = sum(1 for d in diffs if d * expect > 0)
    med = statistics.median(diffs)
    measured = (f"{len(rows)} pairs of {robots} robots: {name_b} {word} {name_a} for {agree}; "
                f"median "
                f"{name_a} {statistics.median(r[3] for r in rows):.4g} {unit}, {name_b} "
                f"{statistics.median(r[4] for r in rows):.4g} {unit}, median difference "
                f"{med:+.4g} {unit}")
    ok = agree > len(rows) / 2 and med * expect > 0
    return Claim(key, title, paper, rule, measured, REPRODUCED if ok else NOT_REPRODUCED, table)


def posture_height(runs: Sequence[RunInfo], min_pairs: int = 3) -> Claim:
    """Claim 3: a fixed low frequency raises the posture z."""
    pairs = _pairs(runs, lambda r: not r.low_frequency, lambda r: r.low_frequency,
                   lambda r: (r.robot, r.task))
    return _paired("claim3_posture_height", "posture height, free against low frequency",
                   "a fixed low stride frequency gives higher postures (z)", "free",
                   "low_frequency", "mm", pairs, lambda r, b: r.value(b, "z"), +1, min_pairs)


def target_speed(runs: Sequence[RunInfo], min_pairs: int = 3) -> Claim:
    """Claim 4: checkpoint robots aim slower (freq·dx)."""
    pairs = _pairs(runs, lambda r: _family(r.task) == "walk" and not r.low_frequency,
                   lambda r: _family(r.task) == "checkpoints" and not r.low_frequency,
                   lambda r: (r.robot, r.task.endswith("energy")))

    def speed(r: RunInfo, b: Any) -> float | None:
        f, dx = r.value(b, "freq"), r.value(b, "dx")
        return None if f is None or dx is None else f * dx

    return _paired("claim4_target_speed", "target speed freq·dx, walk against checkpoints",
                   "robots optimized for the checkpoints aim at a lower speed freq·dx than "
                   "walking ones", "walk", "checkpoints", "mm_s", pairs, speed, -1, min_pairs)


def robot_size(runs: Sequence[RunInfo], min_pairs: int = 3) -> Claim:
    """Claim 5: energy in the score gives smaller robots (Σ morphology, mm)."""
    pairs = _pairs(runs, lambda r: r.task == "walk" and not r.low_frequency,
                   lambda r: r.task == "walk-energy" and not r.low_frequency,
                   lambda r: r.robot)

    return _paired("claim5_robot_size", "robot size, distance against distance-energy",
                   "energy in the score gives smaller robots (sum of the morphology "
                   "parameters)", "distance", "energy", "mm", pairs, tables_robot_size, -1,
                   min_pairs)


def corpus_table(runs: Sequence[RunInfo]) -> Claim:
    """Claim 6: every robot walks and reaches every checkpoint."""
    robots = sorted({r.robot for r in runs})
    rows = []
    walkers = reached = with_walk = with_cp = 0
    for robot in robots:
        mine = [r for r in runs if r.robot == robot and not r.low_frequency]
        w = [r for r in mine if _family(r.task) == "walk"]
        c = [r for r in mine if _family(r.task) == "checkpoints"]
        wb = min((b for r in w if (b := _ok_best(r)) is not None),
                 key=lambda b: -float((b.get("terms") or {}).get("x_mm", -math.inf)),
                 default=None)
        cb = max((b for r in c if (b := _ok_best(r)) is not None),
                 key=lambda b: (float((b.get("terms") or {}).get("reached", 0)),
                                -float((b.get("terms") or {}).get("duration_s", math.inf))),
                 default=None)
        wt, ct = (wb or {}).get("terms") or {}, (cb or {}).get("terms") or {}
        does_walk = walks(wt) if w else None
        reaches = reaches_all(ct) if c else None
        with_walk += bool(w)
        with_cp += bool(c)
        walkers += bool(does_walk)
        reached += bool(reaches)
        mass = wt.get("mass_kg", ct.get("mass_kg"))
        rows.append((robot, len(w), len(c), does_walk, wt.get("x_mm"), wt.get("speed_mm_s"),
                     wt.get("energy_nms"), wt.get("impulse_ns"), reaches, ct.get("reached"),
                     ct.get("duration_s") if reaches else None,
                     None if mass is None else 1000.0 * float(mass)))
    table = DataTable("claim6_corpus", ("robot", "walk_runs", "checkpoint_runs", "walks",
                                        "x_mm", "speed_mm_s", "energy_nms", "impulse_ns",
                                        "reaches_all", "waypoints_reached",
                                        "time_to_last_s", "mass_g"), tuple(rows))
    paper = ("all 22 robots of the corpus walk, and all reach every checkpoint after "
             "optimization")
    rule = (f"a robot walks when its best walk goes ≥ {WALK_MIN_MM:.0f} mm forward with a "
            f"contact impulse below {WALK_MAX_IMPULSE_NS:g} N·s; not reproduced as soon as one "
            f"robot with a run fails; reproduced when all {CORPUS_SIZE} robots have both a "
            "walk and a checkpoints run and all succeed")
    measured = (f"{walkers} of {with_walk} robots with a walk run walk; {reached} of {with_cp} "
                "robots with a checkpoints run reach every waypoint")
    failed = walkers < with_walk or reached < with_cp
    complete = len(robots) >= CORPUS_SIZE and with_walk >= CORPUS_SIZE and with_cp >= CORPUS_SIZE
    verdict = NOT_REPRODUCED if failed else REPRODUCED if complete else TOO_FEW
    return Claim(table.name, "every robot", paper, rule, measured, verdict, table)


def all_claims(runs: Sequence[RunInfo]) -> list[Claim]:
    """The six claims, in the paper's order."""
    return [phases(runs), locus_x(runs), posture_height(runs), target_speed(runs),
            robot_size(runs), corpus_table(runs)]
