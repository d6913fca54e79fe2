"""Scores of the paper's experiments (minimized), as pure functions of a trajectory.

Every score returns a :class:`ScoreResult`: the value the optimizer minimizes, a
status and all its named terms (STYLE rule 10). Notation (docs/facts.md, Experiments):
x the forward (+X) displacement (mm), T the duration (s), E the energy cost
Σ|τ|·Δt (N·m·s), C the accumulated contact impulse of self-collisions and of
ground contacts by non-foot links (N·s), crawl factor 1 + C⁴.

Walk forward (6 s): the implementation's score is E·(1 + C⁴)/(T·|x|), and the
speed variant drops E. Here:

- x > 0: v = cost/(T·x), cost = 1 + C⁴ ("distance") or E·(1 + C⁴) ("distance-energy");
  score = bounded(v), with B = 10⁹: v itself up to B/2, then squashed below B
  (see :func:`bounded`; it keeps the score finite as x → 0⁺).
- x ≤ 0: score = B + bounded(−x). The |x| of the implementation rewarded walking
  backwards; a user asking for "forward" expects +X. With this choice every forward
  walk beats every backward one, the score is continuous at x = 0 (both sides → B)
  and decreasing in x everywhere (strictly for x ≤ 0, and for x > 0 when cost > 0),
  so the optimizer is still pushed towards +X from a backward walker (less backward
  is better).

Checkpoints (15 s): waypoints (500, 0) → (500, 500) → (800, 500) → (0, 0) mm relative
to the start position, each reached within 100 mm, in order. Not all reached:
score = 10⁶ × waypoints left + bounded₁₀⁶(distance from the final position to the
current waypoint, mm). All reached (at time T_f): score = bounded₁₀⁶(T_f·(1 + C⁴))
(or × E), with T_f, E and C taken at the moment the last waypoint is reached.
``bounded`` is the identity up to 5·10⁵ (every realistic distance, every finished
run that does not crawl hard) and squashes the rest below 10⁶, keeping the order:
each stage stays inside its 10⁶-wide band, so reaching one more waypoint always
pays, however much the robot crawled (C = 45 N·s, a body lying on the ground for
15 s, already gives 15·C⁴ ≈ 6·10⁷).

Failures (STYLE rule 5): an evaluation that is not ``ok`` scores from the one
penalty table, :data:`PENALTIES` and :func:`penalty`, above every ok score (all are
below :data:`OK_SCORE_BOUND`). Failures still rank, so that a generation of them is
not flat: an ``unstable`` run scores in [3·10⁹, 4·10⁹), the earlier it blew up the
higher; an ``infeasible`` candidate (its starting posture intersects itself, nothing
simulated) in [4·10⁹, 5·10⁹), the deeper the overlap the higher; ``timeout`` and
``failed`` (no figure to grade them by) score 5·10⁹ and 6·10⁹. Candidates outside the
parameter box score docs/facts.md's 10¹⁰ + violation (:func:`out_of_range_score`), above
every penalty.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from legbots_core.errors import LegbotsError

FloatArray = NDArray[np.float64]

WALK_BOUND = 1e9
"""B: ok forward walks score in [0, B), backward ones in [B, 2B)."""
STAGE = 1e6
"""Width of a checkpoint stage (the paper's "giant steps")."""
WAYPOINTS_MM: tuple[tuple[float, float], ...] = ((500.0, 0.0), (500.0, 500.0), (800.0, 500.0),
                                                (0.0, 0.0))
REACH_RADIUS_MM = 100.0
OK_SCORE_BOUND = 2.0 * WALK_BOUND
"""Every ok score of every experiment is below this."""
OUT_OF_RANGE_BASE = 1e10


class Status(enum.StrEnum):
    """Outcome of an evaluation."""

    OK = "ok"
    UNSTABLE = "unstable"  # NaN, bodies flying off, contacts exploding: stopped early
    INFEASIBLE = "infeasible"  # the starting posture intersects itself: not simulated
    TIMEOUT = "timeout"  # wall-clock budget exceeded
    FAILED = "failed"  # the evaluation raised (compilation, engine error)


PENALTIES: Mapping[Status, float] = {
    Status.UNSTABLE: 3e9,
    Status.INFEASIBLE: 4e9,
    Status.TIMEOUT: 5e9,
    Status.FAILED: 6e9,
}
"""The lowest score of each non-ok status (the base of its band); see :func:`penalty`."""

PENALTY_BAND = 1e9
"""Width of a graded penalty's band: every unstable score lies below every infeasible one."""


def penalty(status: Status, *, completed: float | None = None,
            depth_mm: float | None = None) -> float:
    """The score of a non-ok evaluation: the one penalty table.

    Args:
        status: any status but ok.
        completed: unstable only: the fraction of the episode simulated before it
            blew up, in [0, 1]; the score is base + band·(1 − completed) (later is
            better, and a run that blew up at once scores the top of the band).
        depth_mm: infeasible only: the deepest interpenetration of the starting
            posture, mm ≥ 0; the score is base + bounded(depth) (shallower is better).

    Raises:
        ValueError: ok, a graded status without its figure, or a figure out of range.
    """
    if status is Status.OK:
        raise ValueError("an ok evaluation has a score, not a penalty")
    base = PENALTIES[status]
    if status is Status.UNSTABLE:
        if completed is None or not 0.0 <= completed <= 1.0:
            raise ValueError(f"an unstable penalty needs completed in [0, 1], got {completed!r}")
        return _in_band(base, PENALTY_BAND * (1.0 - completed))
    if status is Status.INFEASIBLE:
        if depth_mm is None or not depth_mm >= 0.0:
            raise ValueError(f"an infeasible penalty needs depth_mm >= 0, got {depth_mm!r}")
        return _in_band(base, bounded(depth_mm, PENALTY_BAND))
    return base


def _in_band(base: float, offset: float) -> float:
    """base + offset, kept strictly below the next band (the sum rounds at 4·10⁹)."""
    return min(base + offset, math.nextafter(base + PENALTY_BAND, 0.0))


class ScoreError(LegbotsError):
    """An unknown score name."""


@dataclass(frozen=True)
class ScoreResult:
    """A score with its status and named terms.

    Attributes:
        score: value to minimize.
        status: outcome of the evaluation.
        terms: every named term (floats, units in the names), for the ledger.
    """

    score: float
    status: Status
    terms: Mapping[str, float] = field(default_factory=dict, hash=False)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """What the scores read from a simulation, sampled k times (e.g. at 50 Hz).

    Attributes:
        t_s: (k,) times, s, non-decreasing.
        xy_mm: (k, 2) body position in the world frame, mm (the robot starts facing +X).
        energy_nms: (k,) cumulative energy cost Σ|τ|·Δt, N·m·s.
        impulse_ns: (k,) cumulative contact impulse C, N·s.
    """

    t_s: FloatArray
    xy_mm: FloatArray
    energy_nms: FloatArray
    impulse_ns: FloatArray

    def __post_init__(self) -> None:
        k = self.t_s.shape[0] if self.t_s.ndim == 1 else -1
        if k < 1:
            raise ValueError(f"t_s must be (k,) with k >= 1, got {self.t_s.shape}")
        if self.xy_mm.shape != (k, 2):
            raise ValueError(f"xy_mm must be ({k}, 2), got {self.xy_mm.shape}")
        for name in ("energy_nms", "impulse_ns"):
            if getattr(self, name).shape != (k,):
                raise ValueError(f"{name} must be ({k},), got {getattr(self, name).shape}")
        if np.any(np.diff(self.t_s) < 0):
            raise ValueError("t_s must be non-decreasing")

    @classmethod
    def from_arrays(
        cls, t_s: ArrayLike, xy_mm: ArrayLike, energy_nms: ArrayLike, impulse_ns: ArrayLike
    ) -> Trajectory:
        """Build from array-likes (copied as float64)."""
        return cls(*(np.array(a, dtype=np.float64) for a in (t_s, xy_mm, energy_nms, impulse_ns)))


def bounded(value: float, bound: float) -> float:
    """Map v ≥ 0 into [0, B) keeping v itself up to B/2 (the paper's values).

    Identity on [0, B/2]; above, B/2 + r·w/(w + r) with w = v − B/2, r = B/2:
    continuous, C¹, strictly increasing, below B. ∞ (and NaN, from ∞·0 with
    absurd impulses) map to B, the top of the band.
    """
    knee = 0.5 * bound
    if not math.isfinite(value):
        return bound
    if value <= knee:
        return value
    over = value - knee
    return knee + knee * (over / (over + knee))  # the ratio first: no overflow near 1e308


def crawl_factor(impulse_ns: float) -> float:
    """1 + C⁴ (the anti-crawling factor), C in N·s (∞ rather than OverflowError)."""
    c2 = impulse_ns * impulse_ns
    return 1.0 + c2 * c2


def penalized(status: Status, terms: Mapping[str, float] | None = None, *,
              completed: float | None = None, depth_mm: float | None = None) -> ScoreResult:
    """The result of a non-ok evaluation: its :func:`penalty` as the score."""
    return ScoreResult(penalty(status, completed=completed, depth_mm=depth_mm), status,
                       dict(terms or {}))


def out_of_range_score(violation: float) -> float:
    """docs/facts.md: a candidate outside the box scores 1e10 + violation (not simulated)."""
    return OUT_OF_RANGE_BASE + violation


def walk_score(traj: Trajectory, *, with_energy: bool) -> ScoreResult:
    """Walk forward along +X ("distance", or "distance-energy" with the energy).

    Args:
        traj: the episode, at least two samples over a positive duration.
        with_energy: multiply the cost by the energy E.

    Returns:
        The score of the module docstring with terms x_mm, y_mm, duration_s,
        energy_nms, impulse_ns, crawl_factor, cost, speed_mm_s.
    """
    duration = float(traj.t_s[-1] - traj.t_s[0])
    if duration <= 0.0:
        raise ValueError("a walk score needs a positive duration")
    x, y = (traj.xy_mm[-1] - traj.xy_mm[0]).tolist()
    energy = float(traj.energy_nms[-1] - traj.energy_nms[0])
    impulse = float(traj.impulse_ns[-1] - traj.impulse_ns[0])
    crawl = crawl_factor(impulse)
    cost = crawl * energy if with_energy else crawl
    if x > 0.0:
        value = bounded(cost / (duration * x), WALK_BOUND)
    else:
        value = WALK_BOUND + bounded(-x, WALK_BOUND)
    terms = {
        "x_mm": x, "y_mm": y, "duration_s": duration, "energy_nms": energy,
        "impulse_ns": impulse, "crawl_factor": crawl, "cost": cost,
        "speed_mm_s": x / duration,
    }
    return ScoreResult(value, Status.OK, terms)


def next_waypoint(
    index: int,
    xy_mm: ArrayLike,
    waypoints_mm: Sequence[tuple[float, float]] = WAYPOINTS_MM,
    radius_mm: float = REACH_RADIUS_MM,
) -> int:
    """Advance the current waypoint index from one position (for the 50 Hz loop).

    Args:
        index: index of the current waypoint (len(waypoints) when all are reached).
        xy_mm: (2,) body position relative to the start, mm.
        waypoints_mm: the waypoints, in order.
        radius_mm: reach radius.

    Returns:
        The new index (waypoints within the radius are passed, in order).
    """
    p = np.asarray(xy_mm, dtype=np.float64)
    while index < len(waypoints_mm):
        wx, wy = waypoints_mm[index]
        if math.hypot(float(p[0]) - wx, float(p[1]) - wy) > radius_mm:
            break
        index += 1
    return index


def reach_samples(
    traj: Trajectory,
    waypoints_mm: Sequence[tuple[float, float]] = WAYPOINTS_MM,
    radius_mm: float = REACH_RADIUS_MM,
) -> list[int]:
    """Sample index at which each waypoint is reached, in order (positions relative
    to the first sample); the list stops at the first waypoint never reached."""
    rel = traj.xy_mm - traj.xy_mm[0]
    out: list[int] = []
    start = 0
    for wx, wy in waypoints_mm:
        dist = np.hypot(rel[start:, 0] - wx, rel[start:, 1] - wy)
        hits = np.flatnonzero(dist <= radius_mm)
        if hits.size == 0:
            break
        start += int(hits[0])
        out.append(start)
    return out


def checkpoint_score(
    traj: Trajectory,
    *,
    with_energy: bool,
    waypoints_mm: Sequence[tuple[float, float]] = WAYPOINTS_MM,
    radius_mm: float = REACH_RADIUS_MM,
) -> ScoreResult:
    """Checkpoints: the staged score, then duration (× energy) × (1 + C⁴).

    Args:
        traj: the episode (it may stop when the last waypoint is reached).
        with_energy: multiply the finished score by the energy E.
        waypoints_mm: the waypoints relative to the start, mm.
        radius_mm: reach radius, mm.

    Returns:
        The score of the module docstring with terms reached, left, distance_mm,
        duration_s, energy_nms, impulse_ns, crawl_factor, cost (0 unless finished).
    """
    reached = reach_samples(traj, waypoints_mm, radius_mm)
    n = len(waypoints_mm)
    left = n - len(reached)
    end = reached[-1] if left == 0 and reached else len(traj.t_s) - 1
    duration = float(traj.t_s[end] - traj.t_s[0])
    energy = float(traj.energy_nms[end] - traj.energy_nms[0])
    impulse = float(traj.impulse_ns[end] - traj.impulse_ns[0])
    crawl = crawl_factor(impulse)
    if left == 0:
        distance = 0.0
        cost = duration * crawl * (energy if with_energy else 1.0)
        value = bounded(cost, STAGE)
    else:
        wx, wy = waypoints_mm[n - left]
        rx, ry = (traj.xy_mm[-1] - traj.xy_mm[0]).tolist()
        distance = math.hypot(rx - wx, ry - wy)
        cost = 0.0
        value = STAGE * left + bounded(distance, STAGE)
    terms = {
        "reached": float(n - left), "left": float(left), "distance_mm": distance,
        "duration_s": duration, "energy_nms": energy, "impulse_ns": impulse,
        "crawl_factor": crawl, "cost": cost,
    }
    return ScoreResult(value, Status.OK, terms)


def _walk(with_energy: bool) -> Callable[[Trajectory], ScoreResult]:
    return lambda traj: walk_score(traj, with_energy=with_energy)


def _checkpoints(with_energy: bool) -> Callable[[Trajectory], ScoreResult]:
    return lambda traj: checkpoint_score(traj, with_energy=with_energy)


SCORES: Mapping[str, Callable[[Trajectory], ScoreResult]] = {
    "distance": _walk(False),
    "distance-energy": _walk(True),
    "checkpoints": _checkpoints(False),
    "checkpoints-energy": _checkpoints(True),
}
"""Score name -> function of a trajectory (the walk scores want 6 s episodes, the
checkpoint scores 15 s ones)."""


def get_score(name: str) -> Callable[[Trajectory], ScoreResult]:
    """The score function registered under ``name``.

    Raises:
        ScoreError: unknown name (the message lists the known ones).
    """
    try:
        return SCORES[name]
    except KeyError:
        raise ScoreError(f"unknown score '{name}'; known: {', '.join(SCORES)}") from None
