"""The servo model against the formulas of docs/facts.md and an independent scalar version."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legbots_core.servo import (
    ServoBank,
    ServoParams,
    ServoState,
    servo_init,
    servo_step,
    torque_limit,
)

P = ServoParams()
W_MAX = 4.0 * math.pi


def torque(omega: float, error_rad: float, params: ServoParams = P) -> float:
    """τ for velocity estimate ω and position error θ* − θ (θ = 0, at rest since last step)."""
    state = ServoState(np.array([omega / params.filter_keep]), np.zeros(1), np.zeros(1))
    _, tau = servo_step(params, state, np.zeros(1), np.array([error_rad]))
    return float(tau[0])


def scalar_reference(
    omega0: float, prev: float, theta: float, target: float, brake_on_torque: bool = False
) -> tuple[float, float]:
    """docs/facts.md's control law for one joint, written independently with Python floats."""
    omega = 0.8 * omega0 + 0.2 * (theta - prev) / 0.001
    omega_set = max(-W_MAX, min(W_MAX, 30.0 * (target - theta)))
    drive = omega_set - omega if brake_on_torque else omega_set
    if drive * omega <= 0.0:  # braking (or at rest): full torque
        limit = 0.5
    else:
        limit = 0.5 * (1.0 - min(abs(omega) / W_MAX, 1.0))
    return omega, max(-limit, min(limit, 0.04 * (omega_set - omega)))


def test_defaults_are_the_xl320_constants() -> None:
    assert (P.gain_per_s, P.tau_max_nm, P.kd_nm_s_rad, P.filter_keep, P.dt_s) == (
        30.0, 0.5, 0.04, 0.8, 0.001)
    assert P.omega_max_rad_s == pytest.approx(4.0 * math.pi, rel=1e-15)


@pytest.mark.parametrize("field", ["gain_per_s", "omega_max_rad_s", "tau_max_nm", "dt_s"])
def test_params_reject_non_positive_constants(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        ServoParams(**{field: 0.0})  # type: ignore[arg-type]


def test_filter_step_response_follows_the_geometric_closed_form() -> None:
    """θ ramps at v from rest: ω_k = v·(1 − 0.8^k)."""
    v = 2.0
    state = servo_init([0.0])
    for k in range(1, 30):
        state, _ = servo_step(P, state, [v * k * P.dt_s], [0.0])
        assert state.omega_rad_s[0] == pytest.approx(v * (1.0 - 0.8**k), rel=1e-9)


def test_linear_region_torque_is_kd_times_gain_times_error() -> None:
    for err in (-0.1, -0.01, 0.003, 0.2):
        assert torque(0.0, err) == pytest.approx(0.04 * 30.0 * err, rel=1e-12)


def test_velocity_setpoint_is_clamped_at_omega_max() -> None:
    strong = ServoParams(tau_max_nm=10.0)  # no torque clamp: τ = kd·ω* exposes ω*
    for err in (1.0, 3.0, 100.0):
        assert torque(0.0, err, strong) == pytest.approx(0.04 * W_MAX, rel=1e-12)
        assert torque(0.0, -err, strong) == pytest.approx(-0.04 * W_MAX, rel=1e-12)


def test_torque_is_clamped_at_tau_max_at_stall() -> None:
    assert 0.04 * W_MAX > 0.5  # a full setpoint asks for more than the stall torque
    assert torque(0.0, 1.0) == 0.5
    assert torque(0.0, -1.0) == -0.5


@pytest.mark.parametrize("fraction", [0.1, 0.3, 0.5, 0.7, 0.9, 0.99])
def test_motoring_torque_follows_the_linear_torque_speed_limit(fraction: float) -> None:
    """Full forward setpoint at speed ω = f·ω_max: τ = τ_max·(1 − f) (kd·(ω_max − ω) is larger)."""
    for sign in (1.0, -1.0):
        tau = torque(sign * fraction * W_MAX, sign * 1.0)
        assert tau == pytest.approx(sign * 0.5 * (1.0 - fraction), rel=1e-12)


def test_no_motoring_torque_beyond_omega_max() -> None:
    """Overspeed with the setpoint along ω: τ_lim = 0 under docs/facts.md's braking rule."""
    assert torque(1.2 * W_MAX, 1.0) == 0.0
    # The torque-braking rule lets the motor slow down: τ = kd·(ω_max − 1.2 ω_max).
    alt = ServoParams(brake_on_torque=True)
    assert torque(1.2 * W_MAX, 1.0, alt) == pytest.approx(-0.04 * 0.2 * W_MAX, rel=1e-12)


@pytest.mark.parametrize("fraction", [0.5, 0.9, 1.0, 1.5])
def test_braking_gets_the_full_stall_torque_at_any_speed(fraction: float) -> None:
    """ω* opposes ω: τ = clamp(kd·(ω* − ω), ±τ_max), here −τ_max."""
    assert torque(fraction * W_MAX, -1.0) == -0.5
    assert torque(-fraction * W_MAX, 1.0) == 0.5


def test_small_opposing_setpoint_is_linear_while_braking() -> None:
    omega, err = 0.9 * W_MAX, -0.001  # ω* = −0.03 rad/s
    assert torque(omega, err) == pytest.approx(max(-0.5, 0.04 * (-0.03 - omega)), rel=1e-12)


def test_torque_limit_matches_the_written_formula() -> None:
    rng = np.random.default_rng(1)
    for brake_on_torque in (False, True):
        params = ServoParams(brake_on_torque=brake_on_torque)
        for _ in range(50):
            w0, prev, th, tg = rng.normal(0.0, [10.0, 0.01, 0.01, 0.3], size=(7, 4)).T
            state = ServoState(w0, prev, np.zeros(7))
            new, tau = servo_step(params, state, th, tg)
            omega_set = np.clip(30.0 * (tg - th), -W_MAX, W_MAX)
            lim = torque_limit(params, omega_set, new.omega_rad_s)
            expected = np.clip(0.04 * (omega_set - new.omega_rad_s), -lim, lim)
            np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-15)


def test_reference_matches_an_independent_scalar_implementation() -> None:
    rng = np.random.default_rng(2)
    for brake_on_torque in (False, True):
        params = ServoParams(brake_on_torque=brake_on_torque)
        w0, prev, th, tg = rng.normal(0.0, [15.0, 0.02, 0.02, 0.5], size=(200, 4)).T
        new, tau = servo_step(params, ServoState(w0, prev, np.zeros(200)), th, tg)
        for i in range(200):
            omega, t = scalar_reference(w0[i], prev[i], th[i], tg[i], brake_on_torque)
            assert new.omega_rad_s[i] == pytest.approx(omega, rel=1e-12, abs=1e-12)
            assert tau[i] == pytest.approx(t, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("brake_on_torque", [False, True])
def test_bank_is_bit_identical_to_the_reference(brake_on_torque: bool) -> None:
    params = ServoParams(brake_on_torque=brake_on_torque)
    rng = np.random.default_rng(3)
    n = 12
    theta = rng.normal(0.0, 0.5, n)
    bank, state = ServoBank(params, theta), servo_init(theta)
    for k in range(300):
        target = np.sin(0.01 * k + np.arange(n)) * 1.5
        theta = theta + rng.normal(0.0, 0.01, n)
        state, tau_ref = servo_step(params, state, theta, target)
        tau = bank.step(theta, target)
        assert np.array_equal(tau, tau_ref)
    snap = bank.state()
    assert np.array_equal(snap.omega_rad_s, state.omega_rad_s)
    assert np.array_equal(snap.abs_torque_sum_nm, state.abs_torque_sum_nm)
    assert bank.energy_nms == state.energy_nms(params)


def test_energy_is_the_sum_of_abs_torque_times_dt() -> None:
    bank = ServoBank(P, np.zeros(3))
    total = 0.0
    for k in range(100):
        tau = bank.step(np.full(3, 0.001 * k), np.array([0.5, -0.5, 0.0]))
        total += float(np.abs(tau).sum()) * P.dt_s
    assert bank.energy_nms == pytest.approx(total, rel=1e-12)
    assert bank.energy_nms > 0.0
    bank.reset(np.zeros(3))
    assert bank.energy_nms == 0.0
    assert np.array_equal(bank.state().omega_rad_s, np.zeros(3))


def test_closed_loop_joint_settles_on_its_target() -> None:
    """A 5e-4 kg·m² load driven by the servo (semi-implicit Euler) reaches a 0.5 rad step."""
    inertia, theta, omega = 5e-4, 0.0, 0.0
    bank = ServoBank(P, [theta])
    peak = 0.0
    for _ in range(1500):
        tau = float(bank.step(np.array([theta]), np.array([0.5]))[0])
        omega += tau / inertia * P.dt_s
        theta += omega * P.dt_s
        peak = max(peak, abs(omega))
    assert theta == pytest.approx(0.5, abs=2e-3)
    assert peak <= 1.05 * W_MAX  # the torque-speed limit caps the speed


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(w0=st.floats(-60.0, 60.0), dth=st.floats(-0.05, 0.05), err=finite,
       brake_on_torque=st.booleans())
def test_torque_is_bounded_and_follows_the_velocity_error(
    w0: float, dth: float, err: float, brake_on_torque: bool
) -> None:
    params = ServoParams(brake_on_torque=brake_on_torque)
    state = ServoState(np.array([w0]), np.zeros(1), np.zeros(1))
    new, tau_arr = servo_step(params, state, np.array([dth]), np.array([dth + err]))
    tau, omega = float(tau_arr[0]), float(new.omega_rad_s[0])
    omega_set = max(-W_MAX, min(W_MAX, 30.0 * err))
    assert abs(tau) <= 0.5
    assert tau * (omega_set - omega) >= 0.0  # τ never pushes against ω* − ω
    if tau == 0.0 and 0.04 * (omega_set - omega) != 0.0:  # (a subnormal ω underflows to 0)
        assert abs(omega) >= W_MAX * (1.0 - 1e-12)  # only an exhausted limit gives zero
