"""The generic open-loop controller of the paper (§4, Fig. 6; docs/facts.md, Controller).

Each leg k follows the same periodic foot trajectory, shifted by its phase:
φ_k = (p_k + f·t) mod 1 with p_1 = 0. Two periodic cubic Hermite splines on
[0, 1) shape it, with the support ratio s:

- step (fore-aft, a multiplier of the step vector), knots (phase, value, slope):
  (0, +½, −1/s), (s, −½, −1/s), (s + (1 − s)/2, lX, lS/s), (1, +½, −1/s).
  During support the foot runs the straight segment +½ → −½ at constant speed.
- rise (height, mm): (0, 0, 0), (s, 0, 0), (s + (1 − s)/2, lH, 0), (1, 0, 0).

Foot target of leg k in the body frame (mm): its rest point (x·x₀, y·y₀) rotated
by step(φ)·dθ about the body centre, then shifted by step(φ)·(dx, dy); height
rise(φ) − z. (x₀, y₀) is the leg's tip at the zero pose, x and y the posture
multipliers, z the body height. Joint angles come from the robot package's IK;
this module stops at Cartesian targets.

Parameters: the paper counts (n − 1) + 8 (x, y, z, freq, lX, lH, lS, support and
p2..pn). docs/facts.md and the paper's Fig. 14 ("the speed the controller tries to reach,
frequency · dx") also optimize the forward step dx, so :func:`gait_space` has
(n − 1) + 9 parameters, dx included; :meth:`ParamSpace.without` drops any of them.

Degenerate support: s = 0 or 1 makes a segment of zero length (infinite slope
−1/s or a teleporting swing). The splines clamp s to [SUPPORT_MIN, 1 − SUPPORT_MIN]
and say so in :func:`step_knots`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from legbots_core.experiment.reader import Locator
from legbots_core.inputs import InputFileError, load_gait_file, parse_toml, read_text
from legbots_core.params import Param, ParameterError, ParamSpace

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

SUPPORT_MIN = 0.01
"""Smallest support ratio (and swing ratio) used by the splines."""

# (name, low, high, default, unit, doc): docs/facts.md, Controller. Continuous (quantum 0).
_BASE_SPECS: tuple[tuple[str, float, float, float, str, str], ...] = (
    ("x", 0.0, 3.0, 0.8, "1", "posture: multiplier of the tips' rest x"),
    ("y", 0.0, 3.0, 0.8, "1", "posture: multiplier of the tips' rest y"),
    ("z", 0.0, 300.0, 50.0, "mm", "posture: body height above the feet"),
    ("freq", 0.0, 4.0, 2.0, "Hz", "stride frequency"),
    ("lX", -1.0, 1.0, 0.0, "1", "raised locus: fore-aft position (× step)"),
    ("lH", 0.0, 100.0, 20.0, "mm", "raised locus: height"),
    ("lS", 0.0, 10.0, 1.0, "1", "raised locus: fore-aft speed (× 1/support)"),
    ("support", 0.0, 1.0, 0.5, "1", "support ratio of each leg"),
    ("dx", -300.0, 300.0, 60.0, "mm", "forward step per stride"),
)
_STEER_SPECS: tuple[tuple[str, float, float, float, str, str], ...] = (
    ("maxTurn", 0.0, 3.0, 0.8, "rad", "checkpoints: largest turn per stride |dθ|"),
    ("kt", 0.0, 3.0, 0.7, "1", "checkpoints: heading gain (turn per rad of error)"),
)


def default_phase(k: int) -> float:
    """Default phase of leg k (1-based): 0.5 for even k, 0 for odd k (a trot for 4 legs)."""
    return 0.5 if k % 2 == 0 else 0.0


def _param(name: str, low: float, high: float, default: float, unit: str, doc: str) -> Param:
    """A controller parameter: continuous (quantum 0, never rounded)."""
    return Param(name, default, low, high, unit, doc, quantum=0.0)


def gait_space(n_legs: int, *, checkpoints: bool = False) -> ParamSpace:
    """The controller's parameter spec for n legs.

    Args:
        n_legs: number of legs n ≥ 1.
        checkpoints: add the steering law's maxTurn and kt.

    Returns:
        x, y, z, freq, lX, lH, lS, support, dx, p2..pn [, maxTurn, kt].
    """
    if n_legs < 1:
        raise ValueError(f"n_legs must be >= 1, got {n_legs}")
    specs = [_param(*row) for row in _BASE_SPECS]
    specs += [
        _param(f"p{k}", 0.0, 1.0, default_phase(k), "1", f"phase of leg {k} (leg 1 is 0)")
        for k in range(2, n_legs + 1)
    ]
    if checkpoints:
        specs += [_param(*row) for row in _STEER_SPECS]
    return ParamSpace(tuple(specs))


@dataclass(frozen=True)
class Gait:
    """Controller parameters (validated values; build with :func:`gait_from_values`).

    Attributes:
        x: posture multiplier of the rest tips' x.
        y: posture multiplier of the rest tips' y.
        z_mm: body height, mm (feet at −z in the body frame during support).
        freq_hz: stride frequency f, Hz.
        lx: raised locus fore-aft position, in step units.
        lh_mm: raised locus height, mm.
        ls: raised locus speed; the step slope there is ls/support.
        support: support ratio s.
        dx_mm: forward step per stride, mm.
        phases: (p_2, ..., p_n), leg 1 having phase 0.
    """

    x: float = 0.8
    y: float = 0.8
    z_mm: float = 50.0
    freq_hz: float = 2.0
    lx: float = 0.0
    lh_mm: float = 20.0
    ls: float = 1.0
    support: float = 0.5
    dx_mm: float = 60.0
    phases: tuple[float, ...] = (0.5, 0.0, 0.5)

    def __post_init__(self) -> None:
        gait_space(self.n_legs).validate(self.values())

    @property
    def n_legs(self) -> int:
        """Number of legs n."""
        return len(self.phases) + 1

    def leg_phases(self) -> FloatArray:
        """(n,) phase offsets (0, p_2, ..., p_n)."""
        return np.array((0.0, *self.phases), dtype=np.float64)

    def values(self) -> dict[str, float]:
        """The parameters under their spec names (see :func:`gait_space`)."""
        out = {
            "x": self.x, "y": self.y, "z": self.z_mm, "freq": self.freq_hz, "lX": self.lx,
            "lH": self.lh_mm, "lS": self.ls, "support": self.support, "dx": self.dx_mm,
        }
        out.update({f"p{k}": p for k, p in enumerate(self.phases, start=2)})
        return out


def gait_from_values(n_legs: int, values: Mapping[str, float] | None = None) -> Gait:
    """Validate named values (missing ones take defaults) into a :class:`Gait`.

    Extra steering names (maxTurn, kt) are accepted and ignored here; see
    :func:`steering_from_values`.

    Raises:
        ParameterError: unknown name or value out of range (also raised by
            ``Gait(...)`` itself).
    """
    v = gait_space(n_legs, checkpoints=True).validate(values or {})
    return Gait(
        x=v["x"], y=v["y"], z_mm=v["z"], freq_hz=v["freq"], lx=v["lX"], lh_mm=v["lH"],
        ls=v["lS"], support=v["support"], dx_mm=v["dx"],
        phases=tuple(v[f"p{k}"] for k in range(2, n_legs + 1)),
    )


def step_knots(gait: Gait) -> FloatArray:
    """Knots of the step spline, (4, 3): rows (phase, value, slope per unit phase).

    The support is clamped to [SUPPORT_MIN, 1 − SUPPORT_MIN].
    """
    s = min(max(gait.support, SUPPORT_MIN), 1.0 - SUPPORT_MIN)
    return np.array([
        [0.0, 0.5, -1.0 / s],
        [s, -0.5, -1.0 / s],
        [s + (1.0 - s) / 2.0, gait.lx, gait.ls / s],
        [1.0, 0.5, -1.0 / s],
    ])


def rise_knots(gait: Gait) -> FloatArray:
    """Knots of the rise spline, (4, 3): rows (phase, height mm, slope mm per unit phase)."""
    s = min(max(gait.support, SUPPORT_MIN), 1.0 - SUPPORT_MIN)
    return np.array([
        [0.0, 0.0, 0.0],
        [s, 0.0, 0.0],
        [s + (1.0 - s) / 2.0, gait.lh_mm, 0.0],
        [1.0, 0.0, 0.0],
    ])


def hermite(knots: FloatArray, phase: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Evaluate a periodic cubic Hermite spline and its derivative.

    Args:
        knots: (m, 3) rows (phase, value, slope), phases increasing from 0 to 1,
            the last row repeating the first's value and slope (periodicity).
        phase: any shape; taken modulo 1.

    Returns:
        (value, d value / d phase), each of the shape of ``phase``.
    """
    ph = np.asarray(phase, dtype=np.float64)
    flat = np.mod(ph.reshape(-1), 1.0)
    val, der = _hermite(knots[:, 0], knots[:, 1], knots[:, 2], flat)
    return val.reshape(ph.shape), der.reshape(ph.shape)


def _hermite(
    knot_phase: FloatArray, values: FloatArray, slopes: FloatArray, ph: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Hermite basis form: knots (m,) each, phases ph (k,) in [0, 1] -> (k,) values, slopes.

    :func:`foot_targets` uses the power-basis coefficients of :func:`foot_plan` instead;
    tests compare the two.
    """
    i = np.minimum(np.searchsorted(knot_phase, ph, side="right") - 1, len(knot_phase) - 2)
    k0 = knot_phase[i]
    h = knot_phase[i + 1] - k0
    u = (ph - k0) / h
    u2 = u * u
    u3 = u2 * u
    p0, p1, m0, m1 = values[i], values[i + 1], slopes[i] * h, slopes[i + 1] * h
    val = (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (3 * u2 - 2 * u3) * p1 \
        + (u3 - u2) * m1
    der = ((6 * u2 - 6 * u) * (p0 - p1) + (3 * u2 - 4 * u + 1) * m0 + (3 * u2 - 2 * u) * m1) / h
    return val, der


@functools.lru_cache(maxsize=256)
def foot_plan(gait: Gait) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per-gait constants of :func:`foot_targets`, computed once (read-only arrays); the
    compiled controller (``legbots_core.sim.legs.feet_kernel``) evaluates the same ones.

    Returns:
        knot phases (4,), 1/segment length (3,), power-basis coefficients (3, 4, 2)
        of [step, rise] on each segment (value = Σ c_j·u^j, u ∈ [0, 1]), leg phases (n,).
    """
    step, rise = step_knots(gait), rise_knots(gait)
    knot_phase = step[:, 0]
    h = np.diff(knot_phase)[:, None]
    val = np.stack([step[:, 1], rise[:, 1]], axis=1)  # (4, 2)
    slope = np.stack([step[:, 2], rise[:, 2]], axis=1)
    p0, p1, m0, m1 = val[:-1], val[1:], slope[:-1] * h, slope[1:] * h
    coef = np.stack([p0, m0, 3 * (p1 - p0) - 2 * m0 - m1, 2 * (p0 - p1) + m0 + m1], axis=1)
    out = (knot_phase, 1.0 / h[:, 0], coef, gait.leg_phases())
    for arr in out:
        arr.setflags(write=False)
    return out


def _step_rise(gait: Gait, t_s: float) -> tuple[FloatArray, FloatArray]:
    """(n,) step (units of the step vector) and rise (mm) of every leg at time t."""
    knot_phase, inv_h, coef, offsets = foot_plan(gait)
    ph = np.mod(offsets + gait.freq_hz * t_s, 1.0)
    i = np.minimum(np.searchsorted(knot_phase, ph, side="right") - 1, 2)
    u = ((ph - knot_phase[i]) * inv_h[i])[:, None]
    c = coef[i]  # (n, 4, 2)
    val = ((c[:, 3] * u + c[:, 2]) * u + c[:, 1]) * u + c[:, 0]
    return val[:, 0], val[:, 1]


@dataclass(frozen=True)
class Steering:
    """Steering inputs (not optimized).

    Attributes:
        dx_mm: forward step per stride, mm.
        dy_mm: lateral step per stride, mm (+Y is left).
        dtheta_rad: turn per stride, rad (+ is counter-clockwise seen from +Z).
    """

    dx_mm: float = 0.0
    dy_mm: float = 0.0
    dtheta_rad: float = 0.0


def leg_phase(gait: Gait, t_s: float) -> FloatArray:
    """(n,) phases φ_k = (p_k + f·t) mod 1 at time t (s)."""
    return np.mod(gait.leg_phases() + gait.freq_hz * t_s, 1.0)


def foot_targets(
    gait: Gait, rest_tips_mm: ArrayLike, t_s: float, steering: Steering | None = None
) -> FloatArray:
    """Foot targets of every leg at time t, in the body frame.

    Args:
        gait: controller parameters (n legs).
        rest_tips_mm: (n, 2) or (n, 3) tips at the zero pose, body frame, mm, in leg
            order (see :func:`leg_order`); only x and y are used.
        t_s: time since the start, s.
        steering: (dx, dy, dθ) per stride; default ``Steering(gait.dx_mm)``.

    Returns:
        (n, 3) targets (x, y, z), mm.
    """
    tips = np.asarray(rest_tips_mm, dtype=np.float64)
    if tips.ndim != 2 or tips.shape[0] != gait.n_legs or tips.shape[1] not in (2, 3):
        raise ValueError(f"rest_tips_mm must be ({gait.n_legs}, 2|3), got {tips.shape}")
    steer = steering if steering is not None else Steering(gait.dx_mm)
    step, rise = _step_rise(gait, t_s)
    rx, ry = gait.x * tips[:, 0], gait.y * tips[:, 1]
    a = step * steer.dtheta_rad
    c, s = np.cos(a), np.sin(a)
    out = np.empty((gait.n_legs, 3))
    out[:, 0] = c * rx - s * ry + step * steer.dx_mm
    out[:, 1] = s * rx + c * ry + step * steer.dy_mm
    out[:, 2] = rise - gait.z_mm
    return out


def leg_order(rest_tips_mm: ArrayLike) -> IntArray:
    """Indices sorting legs counter-clockwise from +X by θ = atan2(y, x) in [0, 2π).

    The paper's order: for a symmetric quadruped, front-left first and
    front-right last. Angles within 1e-9 rad below 2π count as 0.
    """
    tips = np.asarray(rest_tips_mm, dtype=np.float64)
    theta = np.mod(np.arctan2(tips[:, 1], tips[:, 0]), 2.0 * math.pi)
    theta[theta > 2.0 * math.pi - 1e-9] = 0.0
    return np.argsort(theta, kind="stable")


@dataclass(frozen=True)
class SteeringGains:
    """Checkpoint steering law parameters (docs/facts.md, Experiments).

    Attributes:
        max_turn_rad: bound on |dθ| per stride, rad (maxTurn ∈ [0, 3]).
        kt: heading gain, dθ per rad of heading error (kt ∈ [0, 3]).
        dx_max_mm: forward step when facing the target, mm (the gait's dx).
    """

    max_turn_rad: float = 0.8
    kt: float = 0.7
    dx_max_mm: float = 60.0


def steering_from_values(values: Mapping[str, float], dx_max_mm: float) -> SteeringGains:
    """maxTurn and kt from named values (defaults when missing; range-checked).

    Raises:
        ParameterError: a value out of range.
    """
    space = ParamSpace(tuple(_param(*row) for row in _STEER_SPECS))
    v = space.validate({k: values[k] for k in space.names if k in values})
    return SteeringGains(max_turn_rad=v["maxTurn"], kt=v["kt"], dx_max_mm=dx_max_mm)


def heading_error(pos_xy_mm: ArrayLike, yaw_rad: float, target_xy_mm: ArrayLike) -> float:
    """Angle from the body's heading to the target, wrapped to [−π, π), rad."""
    p = np.asarray(pos_xy_mm, dtype=np.float64)
    q = np.asarray(target_xy_mm, dtype=np.float64)
    bearing = math.atan2(float(q[1] - p[1]), float(q[0] - p[0]))
    return (bearing - yaw_rad + math.pi) % (2.0 * math.pi) - math.pi


def steer(previous: Steering, error_rad: float, gains: SteeringGains) -> Steering:
    """One 50 Hz update of the checkpoint steering law (docs/facts.md, Experiments).

    turn ← clamp(0.6·turn + 0.4·kt·e, ±maxTurn); dx ← max(0, 0.6·dx + 0.4·dx_max·cos e).
    Start from ``Steering()`` (at rest); dy stays 0. A NaN error (a body pose gone
    NaN) propagates into the command: the simulation checks finiteness first.

    Args:
        previous: the previous command.
        error_rad: heading error e (see :func:`heading_error`), rad.
        gains: maxTurn, kt, dx_max.

    Returns:
        The new command.
    """
    turn = 0.6 * previous.dtheta_rad + 0.4 * gains.kt * error_rad
    turn = min(max(turn, -gains.max_turn_rad), gains.max_turn_rad)
    dx = max(0.0, 0.6 * previous.dx_mm + 0.4 * gains.dx_max_mm * math.cos(error_rad))
    return Steering(dx_mm=dx, dy_mm=0.0, dtheta_rad=turn)


def check_gait_file(path: str | Path, n_legs: int) -> dict[str, float]:
    """The gait file at ``path`` (:func:`legbots_core.inputs.load_gait_file`) checked
    against the controller's parameters for ``n_legs`` legs, as experiment and robot
    files are: an unknown name or a value out of range names the file, the line and
    the key, and suggests the closest name.

    Raises:
        InputFileError: unreadable or invalid file, unknown name, value out of range.
    """
    values = load_gait_file(path)
    text = read_text(path)
    prefix = "gait." if isinstance(parse_toml(text, str(path)).get("gait"), dict) else ""
    space = gait_space(n_legs, checkpoints=True)
    locate = Locator(text)
    out: dict[str, float] = {}
    for name, value in values.items():
        try:
            out.update(space.validate({name: value}, complete=False))
        except ParameterError as e:
            key = f"{prefix}{name}"
            raise InputFileError(str(path), f"{key}: {e.reason}", locate(key)) from None
    return out
