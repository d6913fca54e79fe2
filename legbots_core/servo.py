"""The XL-320 servo model, vectorized over joints (docs/facts.md, Servo model; paper §5.1).

Every 1 ms physics step, per joint:

1. velocity estimate   ω ← a·ω + (1 − a)·Δθ/Δt                     (a = 0.8)
2. velocity setpoint   ω* = clamp(K·(θ* − θ), ±ω_max)               (K = 30 s⁻¹, ω_max = 4π)
3. torque limit        τ_lim = τ_max·(1 − min(|ω|/ω_max, 1))          (τ_max = 0.5 N·m)
                       τ_lim = τ_max when braking (ω* does not point along ω)
4. torque command      τ = clamp(k_d·(ω* − ω), ±τ_lim)              (k_d = 0.04 N·m·s/rad)
5. energy              E += Σ|τ|·Δt                                  (N·m·s)

Step 3 is computed as τ_lim = max(τ_max − (τ_max/ω_max)·max(m, 0), 0) with
m = sign(ω*)·ω, the velocity along the setpoint's direction: the same function
(m = |ω| when motoring, m ≤ 0 when braking), in fewer operations. Braking is
ω*·ω ≤ 0; at ω = 0 both branches give τ_max, and at ω* = 0 the command
−k_d·ω opposes the motion, so the full torque is available.

Braking variants: docs/facts.md states the implementation's rule, full τ_max when the
setpoint opposes the measured velocity. A DC motor really brakes whenever the
*torque* opposes the velocity ((ω* − ω)·ω < 0, which also covers slowing down
towards a target without reversing); ``brake_on_torque=True`` selects that rule
(m = sign(ω* − ω)·ω). The default is the paper's.

Two implementations share these equations:

- :func:`servo_step`: pure, allocating, written plainly; the reference, and what
  tests and one-off callers use.
- :class:`ServoBank`: the hot loop of the simulation. It keeps the state in
  preallocated arrays and updates them in place (21 ufunc calls with ``out``,
  0-d constants, no allocation, no Python loop over joints: about 7 µs per step
  for 12 joints on the reference machine, see ``tests/benchmarks/bench_servo.py``).
  It is mutable on purpose — a frozen state would allocate several arrays per
  1 ms step — and :meth:`ServoBank.state` snapshots it as a frozen
  :class:`ServoState`. Tests check that both give bit-identical torques.

Energy is accumulated per joint as Σ_t |τ| (N·m) and multiplied by Δt when read,
so that the hot loop needs no reduction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from legbots_core.ranges import check_ranges, ranged

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ServoParams:
    """Servo constants (defaults: Robotis XL-320 as in docs/facts.md).

    Attributes:
        gain_per_s: position-to-velocity gain K, s⁻¹.
        omega_max_rad_s: no-load speed ω_max, rad/s.
        tau_max_nm: stall torque τ_max, N·m.
        kd_nm_s_rad: velocity-to-torque gain k_d, N·m·s/rad.
        filter_keep: weight a of the previous velocity estimate (1 − a on the new
            finite difference).
        dt_s: control period Δt, s (one physics step).
        brake_on_torque: braking rule (see the module docstring); False is docs/facts.md's.
    """

    gain_per_s: float = ranged(30.0, 0.0, 1e4, low_open=True)
    omega_max_rad_s: float = ranged(4.0 * math.pi, 0.0, 1e3, low_open=True)
    tau_max_nm: float = ranged(0.5, 0.0, 100.0, low_open=True)
    kd_nm_s_rad: float = ranged(0.04, 0.0, 100.0, low_open=True)
    filter_keep: float = ranged(0.8, 0.0, 0.999)
    dt_s: float = ranged(0.001, 0.0, None, low_open=True)
    brake_on_torque: bool = False

    def __post_init__(self) -> None:
        check_ranges(self, "ServoParams")  # the bounds the experiment files are held to


@dataclass(frozen=True, eq=False)
class ServoState:
    """Servo state of n joints (a snapshot; the arrays are not to be modified).

    Attributes:
        omega_rad_s: (n,) filtered velocity estimates ω, rad/s.
        theta_prev_rad: (n,) joint angles at the previous step, rad.
        abs_torque_sum_nm: (n,) Σ over past steps of |τ|, N·m (energy / Δt).
    """

    omega_rad_s: FloatArray
    theta_prev_rad: FloatArray
    abs_torque_sum_nm: FloatArray

    def energy_nms(self, params: ServoParams) -> float:
        """Energy cost Σ|τ|·Δt over all joints and steps, N·m·s."""
        return float(np.sum(self.abs_torque_sum_nm)) * params.dt_s

    def joint_energy_nms(self, params: ServoParams) -> FloatArray:
        """(n,) energy cost per joint, N·m·s."""
        return self.abs_torque_sum_nm * params.dt_s


def servo_init(theta_rad: ArrayLike) -> ServoState:
    """State at rest at the given angles (ω = 0, no energy spent).

    Args:
        theta_rad: (n,) joint angles, rad.
    """
    theta = np.array(theta_rad, dtype=np.float64, copy=True).reshape(-1)
    return ServoState(np.zeros_like(theta), theta, np.zeros_like(theta))


def torque_limit(params: ServoParams, omega_set: FloatArray, omega: FloatArray) -> FloatArray:
    """Linear torque-speed limit with braking (step 3), as written in docs/facts.md.

    Args:
        params: servo constants.
        omega_set: (n,) velocity setpoints ω*, rad/s.
        omega: (n,) velocity estimates ω, rad/s.

    Returns:
        (n,) τ_lim in [0, τ_max], N·m.
    """
    p = params
    limit = p.tau_max_nm * (1.0 - np.minimum(np.abs(omega) / p.omega_max_rad_s, 1.0))
    drive = omega_set - omega if p.brake_on_torque else omega_set
    return np.where(drive * omega <= 0.0, p.tau_max_nm, limit)


def servo_step(
    params: ServoParams, state: ServoState, theta_rad: ArrayLike, target_rad: ArrayLike
) -> tuple[ServoState, FloatArray]:
    """One control step (the reference implementation).

    Args:
        params: servo constants.
        state: state after the previous step.
        theta_rad: (n,) measured joint angles θ, rad.
        target_rad: (n,) position targets θ*, rad.

    Returns:
        (new state, (n,) joint torques τ in N·m).
    """
    p = params
    theta = np.asarray(theta_rad, dtype=np.float64)
    target = np.asarray(target_rad, dtype=np.float64)
    new_weight = (1.0 - p.filter_keep) / p.dt_s
    omega = p.filter_keep * state.omega_rad_s + new_weight * (theta - state.theta_prev_rad)
    omega_set = np.clip(p.gain_per_s * (target - theta), -p.omega_max_rad_s, p.omega_max_rad_s)
    drive = omega_set - omega if p.brake_on_torque else omega_set
    along = np.maximum(np.sign(drive) * omega, 0.0)
    limit = np.maximum(p.tau_max_nm - (p.tau_max_nm / p.omega_max_rad_s) * along, 0.0)
    tau = np.clip(p.kd_nm_s_rad * (omega_set - omega), -limit, limit)
    return ServoState(omega, theta.copy(), state.abs_torque_sum_nm + np.abs(tau)), tau


def _const(x: float) -> FloatArray:
    """A 0-d float64 array: ufuncs take it faster than a Python float."""
    return np.array(x, dtype=np.float64)


class ServoBank:
    """In-place servo model for the 1 ms loop (see the module docstring).

    Args:
        params: servo constants.
        theta_rad: (n,) initial joint angles, rad (the state starts at rest).

    Attributes:
        params: the constants.
    """

    def __init__(self, params: ServoParams, theta_rad: ArrayLike) -> None:
        self.params = params
        theta = np.asarray(theta_rad, dtype=np.float64).reshape(-1)
        n = theta.shape[0]
        self._omega = np.zeros(n)
        self._prev = theta.copy()
        self._abs_sum = np.zeros(n)
        self._set = np.empty(n)
        self._diff = np.empty(n)
        self._lim = np.empty(n)
        self._tau = np.empty(n)
        self._tmp = np.empty(n)
        p = params
        self._keep = _const(p.filter_keep)
        self._new = _const((1.0 - p.filter_keep) / p.dt_s)
        self._gain = _const(p.gain_per_s)
        self._wmax = _const(p.omega_max_rad_s)
        self._wmin = _const(-p.omega_max_rad_s)
        self._slope = _const(p.tau_max_nm / p.omega_max_rad_s)
        self._tmax = _const(p.tau_max_nm)
        self._kd = _const(p.kd_nm_s_rad)
        self._zero = _const(0.0)

    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return int(self._omega.shape[0])

    @property
    def energy_nms(self) -> float:
        """Energy cost Σ|τ|·Δt so far, N·m·s."""
        return float(self._abs_sum.sum()) * self.params.dt_s  # np.sum's own reduction

    def state(self) -> ServoState:
        """A frozen snapshot of the current state."""
        return ServoState(self._omega.copy(), self._prev.copy(), self._abs_sum.copy())

    def state_arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The live state arrays (ω, θ_prev, Σ|τ|), not copies.

        For the C step loop (legbots_core.sim.steploop), which updates them in place
        exactly as :meth:`step` does, so that :attr:`energy_nms` and :meth:`state` read
        the same state whichever loop ran.
        """
        return self._omega, self._prev, self._abs_sum

    def constants(self) -> dict[str, float]:
        """The constants :meth:`step` multiplies by, as the floats it uses.

        Keys: ``keep`` a, ``fresh`` (1 − a)/Δt, ``gain`` K, ``wmax`` ω_max, ``wmin``
        −ω_max, ``slope`` τ_max/ω_max, ``tmax`` τ_max, ``kd`` k_d (the C step loop takes
        these very values, not its own derivation of them).
        """
        return {"keep": float(self._keep), "fresh": float(self._new),
                "gain": float(self._gain), "wmax": float(self._wmax),
                "wmin": float(self._wmin), "slope": float(self._slope),
                "tmax": float(self._tmax), "kd": float(self._kd)}

    def reset(self, theta_rad: ArrayLike) -> None:
        """Back to rest at the given angles, energy zero."""
        self._omega[:] = 0.0
        self._prev[:] = np.asarray(theta_rad, dtype=np.float64).reshape(-1)
        self._abs_sum[:] = 0.0

    def step(self, theta_rad: FloatArray, target_rad: FloatArray) -> FloatArray:
        """One control step in place.

        Args:
            theta_rad: (n,) float64 measured angles θ, rad.
            target_rad: (n,) float64 position targets θ*, rad.

        Returns:
            (n,) torques τ, N·m. The array is owned by the bank and overwritten at
            the next step: copy it to keep it.
        """
        w, prev, ws, d, lim, tau, tmp = (
            self._omega, self._prev, self._set, self._diff, self._lim, self._tau, self._tmp
        )
        zero = self._zero
        # 1. ω ← a·ω + ((1 − a)/Δt)·(θ − θ_prev) ; θ_prev ← θ
        np.subtract(theta_rad, prev, tmp)
        np.multiply(tmp, self._new, tmp)
        np.multiply(w, self._keep, w)
        np.add(w, tmp, w)
        np.copyto(prev, theta_rad)
        # 2. ω* = clamp(K·(θ* − θ), ±ω_max)
        np.subtract(target_rad, theta_rad, ws)
        np.multiply(ws, self._gain, ws)
        np.minimum(ws, self._wmax, out=ws)
        np.maximum(ws, self._wmin, out=ws)
        # 3. τ_lim = max(τ_max − (τ_max/ω_max)·max(sign(ω*)·ω, 0), 0)
        np.subtract(ws, w, d)
        np.sign(d if self.params.brake_on_torque else ws, tmp)
        np.multiply(tmp, w, tmp)
        np.maximum(tmp, zero, out=tmp)
        np.multiply(tmp, self._slope, tmp)
        np.subtract(self._tmax, tmp, lim)
        np.maximum(lim, zero, out=lim)
        # 4. τ = clamp(k_d·(ω* − ω), ±τ_lim) = copysign(min(k_d·|ω* − ω|, τ_lim), ω* − ω)
        np.abs(d, tau)
        np.multiply(tau, self._kd, tau)
        np.minimum(tau, lim, out=tau)
        # 5. Σ|τ| (energy = Δt·Σ, read by energy_nms)
        np.add(self._abs_sum, tau, self._abs_sum)
        np.copysign(tau, d, tau)
        return tau
