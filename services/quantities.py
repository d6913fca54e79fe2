"""An evaluation in physical units: the one place that turns score terms into words.

Every screen that shows a run's best or an evaluation (``submit``'s live display,
``runs``, ``status``, ``best``, ``watch``, ``evaluate``, the viewer and ``analyze``)
reads the terms of :mod:`legbots_core.scores` through these functions, so a walk is
always "x 2359 mm, 393 mm/s, E 3.26 N·m·s, C 0.25 N·s" and the minimized score only
stands beside it. Units: distance mm, speed mm/s, energy Σ|τ|·Δt N·m·s, contact
impulse of self-collisions and non-foot ground contacts N·s (docs/facts.md,
Experiments and scores).

Gait parameters take their unit and meaning from :func:`legbots_core.gait.gait_space`,
robot parameters from the robot file (:class:`legbots_core.robot.spec.RobotSpec`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from components import corpus
from legbots_core.errors import LegbotsError
from legbots_core.gait import gait_space
from legbots_core.scores import WAYPOINTS_MM

WALK_MIN_MM = 300.0
"""A robot *walks* when its best goes at least this far forward in its episode ..."""
WALK_MAX_IMPULSE_NS = 1.0
"""... with a contact impulse below this (no crawling): experiments/corpus_walk.toml."""

UNSTABLE_REASONS = ("NaN in the state", "the body flew off", "the body moved faster than "
                    "max_speed_m_s", "contact forces exploded (max_contact_n)")
"""What ``unstable_code`` 0..3 means (legbots_core.sim.episode._REASONS, in order)."""

COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("x_mm", "distance", "mm"),
    ("speed_mm_s", "speed", "mm/s"),
    ("energy_nms", "energy", "N·m·s"),
    ("impulse_ns", "contact impulse", "N·s"),
    ("reached", "waypoints reached", f"of {len(WAYPOINTS_MM)}"),
    ("duration_s", "time", "s"),
    ("mass_kg", "mass", "kg"),
)
"""(term, label, unit) of the physical quantities, in the order tables show them."""


def _num(terms: Mapping[str, Any], key: str) -> float | None:
    v = terms.get(key)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def fmt_score(score: Any) -> str:
    """The minimized score, 5 significant digits (— when absent or not finite)."""
    return f"{score:.5g}" if isinstance(score, int | float) and math.isfinite(score) else "—"


def is_checkpoints(terms: Mapping[str, Any]) -> bool:
    """Whether ``terms`` are those of a checkpoints score."""
    return "reached" in terms


def headline(terms: Mapping[str, Any]) -> tuple[str, str, float | None]:
    """(label, unit, value) of the one quantity a chart of the task plots: the forward
    distance for a walk, the waypoints reached for checkpoints."""
    if is_checkpoints(terms):
        return "waypoints reached", f"of {len(WAYPOINTS_MM)}", _num(terms, "reached")
    return "distance", "mm", _num(terms, "x_mm")


def walks(terms: Mapping[str, Any]) -> bool:
    """The corpus criterion: at least 300 mm forward with a contact impulse below 1 N·s."""
    x, c = _num(terms, "x_mm"), _num(terms, "impulse_ns")
    return x is not None and c is not None and x >= WALK_MIN_MM and c < WALK_MAX_IMPULSE_NS


def reaches_all(terms: Mapping[str, Any]) -> bool:
    """Whether a checkpoints evaluation reached every waypoint."""
    r = _num(terms, "reached")
    return r is not None and r >= len(WAYPOINTS_MM)


def physical(terms: Mapping[str, Any]) -> str:
    """The task's quantities of an ok evaluation, short: ``x 2359 mm, 393 mm/s, E 3.26
    N·m·s, C 0.25 N·s`` or ``4/4 waypoints in 9.8 s, E 12.1 N·m·s, C 0.10 N·s``."""
    e, c = _num(terms, "energy_nms"), _num(terms, "impulse_ns")
    tail = "".join([f", E {e:.3g} N·m·s" if e is not None else "",
                    f", C {c:.2f} N·s" if c is not None else ""])
    if is_checkpoints(terms):
        n = len(WAYPOINTS_MM)
        reached = int(_num(terms, "reached") or 0)
        t = _num(terms, "duration_s")
        if reached >= n:
            return f"{reached}/{n} waypoints, the last at {t:.2f} s{tail}"
        d = _num(terms, "distance_mm")
        nxt = f", {d:.0f} mm from the next" if d is not None else ""
        return f"{reached}/{n} waypoints{nxt}{tail}"
    x, v = _num(terms, "x_mm"), _num(terms, "speed_mm_s")
    if x is None:
        return "no walk figures"
    speed = f", {v:.0f} mm/s" if v is not None else ""
    return f"x {x:.0f} mm{speed}{tail}"


def why(status: str, terms: Mapping[str, Any], error: str | None = None) -> str:
    """Why an evaluation is not ok, in words (empty for ok)."""
    if status == "ok":
        return ""
    if status == "infeasible":
        d, n = _num(terms, "overlap_depth_mm"), _num(terms, "overlap_pairs")
        if d is None:
            return "the starting posture intersects itself; not simulated"
        pairs = int(n or 0)
        them = "link pair interpenetrates" if pairs == 1 else "link pairs interpenetrate"
        return f"{pairs} {them} {d:.1f} mm deep at the start or the posture; not simulated"
    if status == "unstable":
        at = _num(terms, "unstable_at_s")
        if at is None:
            at = _num(terms, "sim_time_s")
        code = _num(terms, "unstable_code")
        reason = (UNSTABLE_REASONS[int(code)] if code is not None
                  and 0 <= int(code) < len(UNSTABLE_REASONS) else "the simulation exploded")
        return f"{reason} at {at or 0.0:.2f} s; stopped"
    if status == "timeout":
        return "the evaluation ran out of wall time"
    if status == "failed":
        return error or "the evaluation raised (no error text recorded)"
    return error or status


def outcome(status: str, terms: Mapping[str, Any], score: Any,
            error: str | None = None) -> str:
    """One line for any evaluation: its physical figures (ok) or why it is not ok, then
    the minimized score: ``ok: x 2359 mm, 393 mm/s, E 3.26 N·m·s, C 0.25 N·s (score
    7.0652e-05)``."""
    body = physical(terms) if status == "ok" else why(status, terms, error)
    return f"{status}: {body} (score {fmt_score(score)})"


def summary_fields(terms: Mapping[str, Any]) -> dict[str, float | None]:
    """The physical quantities of ``terms`` by the names of :data:`COLUMNS` (for JSON and
    CSV; None where the task has no such figure)."""
    return {key: _num(terms, key) for key, _, _ in COLUMNS}


def verdict(terms: Mapping[str, Any], status: str, score: float) -> str:
    """The long sentence of ``legbots evaluate``: distance, speed, energy, penalty."""
    if status == "infeasible":
        return f"infeasible: {why(status, terms)}, penalty {score:.4g}"
    if status != "ok":
        return f"{status}: {why(status, terms)}, penalty {score:.3g}"
    if "x_mm" in terms:
        return (f"walked {terms['x_mm']:.0f} mm forward ({terms['speed_mm_s']:.0f} mm/s) and "
                f"{terms['y_mm']:.0f} mm sideways in {terms['duration_s']:.1f} s, energy "
                f"{terms['energy_nms']:.2f} N·m·s, contact impulse {terms['impulse_ns']:.3f} N·s "
                f"(crawl factor {terms['crawl_factor']:.3g}), score {score:.4g}")
    return (f"reached {terms['reached']:.0f} of 4 checkpoints in {terms['duration_s']:.1f} s, "
            f"{terms['distance_mm']:.0f} mm from the next, energy {terms['energy_nms']:.2f} N·m·s,"
            f" score {score:.4g}")


def param_info(name: str, robot_params: Mapping[str, Any] | None = None,
               n_legs: int = 8) -> tuple[str, str]:
    """(unit, one-line meaning) of a gait or robot parameter.

    Args:
        name: the parameter's name (``lH``, ``p3``, ``L1``).
        robot_params: the robot's parameters by name (``legbots_core.robot.spec.Param``,
            with ``unit`` and ``doc``), when known.
        n_legs: legs of the robot (phases p2..pn exist up to n).
    """
    if robot_params and name in robot_params:
        p = robot_params[name]
        return str(getattr(p, "unit", "")), str(getattr(p, "doc", "") or "robot dimension")
    space = gait_space(max(n_legs, 2), checkpoints=True)
    if name in space.names:
        spec = space[name]
        return spec.unit, spec.doc
    return "", ""


_TERM_UNITS = {"_mm_s": "mm/s", "_mm": "mm", "_nms": "N·m·s", "_ns": "N·s", "_s": "s",
               "_kg": "kg"}


def term_unit(name: str) -> str:
    """The unit a score term's name carries (``x_mm`` mm, ``energy_nms`` N·m·s)."""
    for suffix, unit in _TERM_UNITS.items():
        if name.endswith(suffix):
            return unit
    return {"reached": f"of {len(WAYPOINTS_MM)} waypoints", "left": "waypoints"}.get(name, "1")



def parameter_table(robot: str, params: Mapping[str, Any]) -> list[tuple[str, float, str, str]]:
    """(name, value, unit, one-line meaning) of an evaluation's parameters.

    Args:
        robot: the run's robot (corpus id or file), for its morphology's units.
        params: the evaluation's parameters by name.
    """
    specs: dict[str, Any] = {}
    try:
        specs = {p.name: p for p in corpus.load(robot).params}
    except LegbotsError:
        pass  # a robot file that moved: the gait parameters still have their units
    n_legs = 1 + sum(1 for k in params if k[:1] == "p" and k[1:].isdigit())
    return [(k, float(v), *param_info(k, specs, n_legs)) for k, v in params.items()]
