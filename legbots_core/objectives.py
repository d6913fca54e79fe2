"""Objectives: what a multi-objective run minimizes, each a pure function of a record's terms.

A task scores one value (:mod:`legbots_core.scores`); a run may instead search the trade-off
between several objectives (``[task] objectives = ["distance", "energy"]``). Every objective
reads terms the score already stores in the ledger, so the ledger keeps every objective of
every evaluation, old ones included, with no field of its own.

Walking (``walk``, ``walk-energy``):

- ``distance``: forward displacement x, mm, maximized;
- ``speed``: x / T, mm/s, maximized;
- ``energy``: the energy cost E = Σ|τ|·Δt, N·m·s, minimized.

Checkpoints (``checkpoints``, ``checkpoints-energy``):

- ``speed``: progress along the waypoint course per second, mm/s, maximized: the lengths
  of the legs passed plus how far the robot came along the current leg (its length less
  the remaining distance, ≥ 0), over the episode (or the time the last waypoint was
  reached); it grades robots that do not finish;
- ``time``: time to the last waypoint, s, minimized; a robot that does not reach it scores
  the staged score of :func:`legbots_core.scores.checkpoint_score` (10⁶ per waypoint left
  plus the distance to the next, mm), above every finisher;
- ``energy``: as for walking, up to the end of the run.

Values are minimized (a maximized objective is negated). A failed evaluation (any status
but ok), or an ok one without the term, scores its penalty on every objective: the
penalties (≥ 3·10⁹) lie above every ok objective value, so a failure is dominated by every
ok evaluation and failures still rank among themselves.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from legbots_core.errors import LegbotsError
from legbots_core.scores import STAGE, WAYPOINTS_MM, Status, bounded, penalty

Family = Literal["walk", "checkpoints"]


class ObjectiveError(LegbotsError):
    """An objective unknown for the task."""


@dataclass(frozen=True)
class Objective:
    """One objective of a task family.

    Attributes:
        name: the experiment file's name (``distance``, ``energy``, ...).
        label: what it is, with its unit, for tables and figures.
        sense: ``max`` (negated when minimized) or ``min``.
    """

    name: str
    label: str
    sense: Literal["min", "max"]

    def natural(self, terms: Mapping[str, float]) -> float | None:
        """The objective in its own unit and sense, or None when the terms lack it."""
        return _natural(self.name, terms)

    def minimized(self, status: Status | str, score: float, terms: Mapping[str, float]
                  ) -> float:
        """The value told to the optimizer: ±natural, or the record's penalty."""
        if Status(status) is not Status.OK:
            return score if math.isfinite(score) else penalty(Status.FAILED)
        value = self.natural(terms)
        if value is None or not math.isfinite(value):
            return penalty(Status.FAILED)
        return -value if self.sense == "max" else value


OBJECTIVES: Mapping[Family, Mapping[str, Objective]] = {
    "walk": {o.name: o for o in (
        Objective("distance", "distance x (mm)", "max"),
        Objective("speed", "speed x/T (mm/s)", "max"),
        Objective("energy", "energy E (N·m·s)", "min"))},
    "checkpoints": {o.name: o for o in (
        Objective("speed", "course speed (mm/s)", "max"),
        Objective("time", "time to the last waypoint (s)", "min"),
        Objective("energy", "energy E (N·m·s)", "min"))},
}
"""Objectives by task family (legbots_core.sim.episode.Task.name)."""


def _course_mm(waypoints: Sequence[tuple[float, float]]) -> list[float]:
    """Lengths of the course's legs, mm, from the start (0, 0)."""
    points = [(0.0, 0.0), *waypoints]
    return [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points)]


def _natural(name: str, terms: Mapping[str, float]) -> float | None:
    try:
        if "reached" in terms:  # a checkpoints record
            legs = _course_mm(WAYPOINTS_MM)
            reached, duration = int(terms["reached"]), float(terms["duration_s"])
            if name == "energy":
                return float(terms["energy_nms"])
            if name == "time":
                if reached >= len(legs):
                    return duration
                return STAGE * (len(legs) - reached) + bounded(float(terms["distance_mm"]),
                                                               STAGE)
            if name == "speed":
                done = sum(legs[:reached])
                if reached < len(legs):
                    done += max(0.0, legs[reached] - float(terms["distance_mm"]))
                return done / duration if duration > 0 else None
            return None
        if name == "distance":
            return float(terms["x_mm"])
        if name == "speed":
            return float(terms["speed_mm_s"])
        if name == "energy":
            return float(terms["energy_nms"])
    except KeyError:
        return None
    return None


def objectives_of(family: Family, names: Sequence[str]) -> tuple[Objective, ...]:
    """The objectives ``names`` of a task family, in order.

    Raises:
        ObjectiveError: a name the family does not know (the message lists the known ones).
    """
    known = OBJECTIVES[family]
    out = []
    for n in names:
        if n not in known:
            raise ObjectiveError(f"unknown objective {n!r} for {family}; known: "
                                 f"{', '.join(known)}")
        out.append(known[n])
    return tuple(out)


def minimized(objectives: Sequence[Objective], status: Status | str, score: float,
              terms: Mapping[str, float]) -> tuple[float, ...]:
    """The vector told to a multi-objective optimizer, one value per objective."""
    return tuple(o.minimized(status, score, terms) for o in objectives)


def dominates(a: Sequence[float], b: Sequence[float]) -> bool:
    """a Pareto-dominates b (both minimized): no worse anywhere, better somewhere."""
    return all(x <= y for x, y in zip(a, b, strict=True)) and any(
        x < y for x, y in zip(a, b, strict=True))


def pareto_front(points: Sequence[Sequence[float]]) -> list[int]:
    """Indices of the non-dominated points (minimized), in input order; of equal points the
    first is kept."""
    front: list[int] = []
    for i, p in enumerate(points):
        if any(dominates(points[j], p) or (tuple(points[j]) == tuple(p) and j < i)
               for j in range(len(points)) if j != i):
            continue
        front.append(i)
    return front


def hypervolume_2d(points: Sequence[Sequence[float]], reference: Sequence[float]) -> float:
    """Area dominated by ``points`` (two minimized objectives) and bounded by ``reference``.

    Points not strictly better than the reference in both objectives add nothing. Exact:
    the front sorted by the first objective is a staircase of rectangles.
    """
    inside = sorted((float(p[0]), float(p[1])) for p in points
                    if p[0] < reference[0] and p[1] < reference[1])
    area, ceiling = 0.0, float(reference[1])
    for x, y in inside:
        if y < ceiling:
            area += (reference[0] - x) * (ceiling - y)
            ceiling = y
    return area
