"""The generic controller: parameter spec, splines, foot trajectories, steering law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legbots_core.errors import LegbotsError
from legbots_core.gait import (
    Gait,
    Steering,
    SteeringGains,
    foot_targets,
    gait_from_values,
    gait_space,
    heading_error,
    hermite,
    leg_order,
    leg_phase,
    rise_knots,
    steer,
    steering_from_values,
    step_knots,
)
from legbots_core.params import ParameterError
from legbots_core.scores import WAYPOINTS_MM, Trajectory, checkpoint_score, next_waypoint

SQUARE = np.array([[60.0, 50.0, -10.0], [-60.0, 50.0, -10.0], [-60.0, -50.0, -10.0],
                   [60.0, -50.0, -10.0]])  # FL, BL, BR, FR, mm

gaits = st.builds(
    Gait,
    x=st.floats(0.0, 3.0), y=st.floats(0.0, 3.0), z_mm=st.floats(0.0, 300.0),
    freq_hz=st.floats(0.1, 4.0), lx=st.floats(-1.0, 1.0), lh_mm=st.floats(0.0, 100.0),
    ls=st.floats(0.0, 10.0), support=st.floats(0.05, 0.95), dx_mm=st.floats(-300.0, 300.0),
    phases=st.tuples(*[st.floats(0.0, 1.0)] * 3),
)


# --- the parameter spec -------------------------------------------------------------------

@pytest.mark.parametrize("n_legs", [4, 5, 6, 8])
def test_spec_has_n_minus_1_phases_plus_the_nine_named_parameters(n_legs: int) -> None:
    space = gait_space(n_legs)
    assert space.dim == (n_legs - 1) + 9
    assert space.names[:9] == ("x", "y", "z", "freq", "lX", "lH", "lS", "support", "dx")
    assert space.names[9:] == tuple(f"p{k}" for k in range(2, n_legs + 1))
    assert gait_space(n_legs, checkpoints=True).names[-2:] == ("maxTurn", "kt")


def test_spec_ranges_and_defaults_are_the_facts() -> None:
    space = gait_space(6, checkpoints=True)
    table = {s.name: (s.min, s.max, s.default, s.unit) for s in space.specs}
    assert table["x"] == table["y"] == (0.0, 3.0, 0.8, "1")
    assert table["z"] == (0.0, 300.0, 50.0, "mm")
    assert table["freq"] == (0.0, 4.0, 2.0, "Hz")
    assert table["lX"][:3] == (-1.0, 1.0, 0.0)
    assert table["lH"] == (0.0, 100.0, 20.0, "mm")
    assert table["lS"][:3] == (0.0, 10.0, 1.0)
    assert table["support"][:3] == (0.0, 1.0, 0.5)
    assert table["dx"] == (-300.0, 300.0, 60.0, "mm")
    assert [table[f"p{k}"][2] for k in range(2, 7)] == [0.5, 0.0, 0.5, 0.0, 0.5]
    assert table["maxTurn"][:3] == (0.0, 3.0, 0.8)
    assert table["kt"][:3] == (0.0, 3.0, 0.7)


def test_default_gait_is_a_trot_and_matches_the_spec_defaults() -> None:
    assert Gait().values() == gait_space(4).defaults()
    assert gait_from_values(4) == Gait()


@settings(max_examples=100, deadline=None)
@given(u=st.lists(st.floats(0.0, 1.0), min_size=12, max_size=12))
def test_normalize_inverts_denormalize(u: list[float]) -> None:
    space = gait_space(4)
    values = space.denormalize(u)
    assert all(s.min <= values[s.name] <= s.max for s in space.specs)
    np.testing.assert_allclose(space.normalize(values), u, atol=1e-12)


def test_normalize_maps_the_range_onto_the_unit_interval() -> None:
    space = gait_space(4)
    u = space.normalize({"z": 300.0, "dx": -300.0, "freq": 1.0})
    assert u[space.names.index("z")] == 1.0
    assert u[space.names.index("dx")] == 0.0
    assert u[space.names.index("freq")] == 0.25


@pytest.mark.parametrize(("values", "name"), [
    ({"freq": 4.5}, "freq"), ({"lH": -1.0}, "lH"), ({"p3": 1.2}, "p3"),
    ({"z": float("nan")}, "z"), ({"bogus": 1.0}, "bogus"), ({"p5": 0.5}, "p5"),
    ({"lx": 0.1}, "lx"),
])
def test_bad_values_and_names_raise_a_legbots_error_naming_the_parameter(
    values: dict[str, float], name: str
) -> None:
    with pytest.raises(ParameterError, match=f"'{name}'") as info:
        gait_from_values(4, values)
    assert isinstance(info.value, LegbotsError)
    assert info.value.parameter == name


def test_unknown_name_suggests_the_close_one() -> None:
    with pytest.raises(ParameterError, match="did you mean 'lX'"):
        gait_space(4).validate({"lx": 0.0})


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(ParameterError, match="'support'"):
        Gait(support=1.5)


def test_denormalize_rejects_points_outside_the_box_and_violation_measures_them() -> None:
    space = gait_space(4)
    u = np.full(space.dim, 0.5)
    u[3] = 1.25
    with pytest.raises(ParameterError, match="'freq'"):
        space.denormalize(u)
    u[0] = -0.5
    assert space.violation(u) == pytest.approx(0.75)
    assert space.violation(np.full(space.dim, 0.5)) == 0.0
    with pytest.raises(ParameterError):
        space.denormalize(np.zeros(3))


def test_without_drops_a_parameter_for_the_fixed_frequency_variant() -> None:
    space = gait_space(4).without(["freq"])
    assert "freq" not in space.names and space.dim == 11
    with pytest.raises(ParameterError):
        gait_space(4).without(["nope"])


# --- splines ------------------------------------------------------------------------------

def test_knots_are_the_ones_of_facts() -> None:
    gait = Gait(support=0.6, lx=0.3, ls=2.0, lh_mm=25.0)
    np.testing.assert_allclose(step_knots(gait), [[0.0, 0.5, -1 / 0.6], [0.6, -0.5, -1 / 0.6],
                                                  [0.8, 0.3, 2.0 / 0.6], [1.0, 0.5, -1 / 0.6]])
    np.testing.assert_allclose(rise_knots(gait), [[0.0, 0.0, 0.0], [0.6, 0.0, 0.0],
                                                  [0.8, 25.0, 0.0], [1.0, 0.0, 0.0]])
    assert step_knots(Gait(support=0.0))[1, 0] == 0.01  # degenerate support is clamped


@settings(max_examples=60, deadline=None)
@given(gait=gaits)
def test_splines_pass_through_their_knots_with_their_slopes(gait: Gait) -> None:
    for knots in (step_knots(gait), rise_knots(gait)):
        val, der = hermite(knots, knots[:-1, 0])
        np.testing.assert_allclose(val, knots[:-1, 1], atol=1e-12)
        np.testing.assert_allclose(der, knots[:-1, 2], rtol=1e-9, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(gait=gaits, phase=st.floats(0.0, 1.0))
def test_splines_are_periodic(gait: Gait, phase: float) -> None:
    for knots in (step_knots(gait), rise_knots(gait)):
        a, da = hermite(knots, phase)
        b, db = hermite(knots, phase + 1.0)
        c, _ = hermite(knots, phase - 3.0)
        assert a == pytest.approx(float(b), abs=1e-9) and a == pytest.approx(float(c), abs=1e-9)
        assert da == pytest.approx(float(db), rel=1e-6, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(gait=gaits)
def test_splines_are_c1_across_every_knot_including_the_wrap(gait: Gait) -> None:
    eps = 1e-9
    for knots in (step_knots(gait), rise_knots(gait)):
        # Bounds of a cubic Hermite segment's |slope| and |curvature| from its knots.
        h = float(np.diff(knots[:, 0]).min())
        v, m = float(np.ptp(knots[:, 1])), float(np.abs(knots[:, 2]).max())
        slope_bound, curv_bound = 1.5 * v / h + 2 * m, 6 * v / h**2 + 6 * m / h
        for k in knots[:-1, 0]:
            left, dleft = hermite(knots, k - eps)
            right, dright = hermite(knots, k + eps)
            assert abs(float(right - left)) <= 2 * eps * slope_bound + 1e-12
            assert abs(float(dright - dleft)) <= 2 * eps * curv_bound + 1e-9 * (1 + m)


def test_spline_derivative_matches_finite_differences() -> None:
    knots = step_knots(Gait(lx=0.3, ls=2.0, support=0.6))
    ph = np.linspace(0.013, 0.987, 97)
    h = 1e-6
    val_p, _ = hermite(knots, ph + h)
    val_m, _ = hermite(knots, ph - h)
    _, der = hermite(knots, ph)
    np.testing.assert_allclose(der, (val_p - val_m) / (2 * h), rtol=1e-5, atol=1e-5)


# --- foot trajectories --------------------------------------------------------------------

def stance_times(gait: Gait, leg: int, count: int = 41) -> np.ndarray:
    """Times over leg ``leg``'s support phase [0, s] of the first stride."""
    start = float((-gait.leg_phases()[leg]) % 1.0) / gait.freq_hz
    return start + np.linspace(0.0, gait.support, count) / gait.freq_hz


@pytest.mark.parametrize("leg", [0, 1, 2, 3])
def test_stance_is_a_straight_constant_speed_segment_on_the_ground(leg: int) -> None:
    gait = Gait(support=0.6, freq_hz=1.5, lx=0.4, ls=3.0, dx_mm=80.0, z_mm=70.0)
    steering = Steering(dx_mm=80.0, dy_mm=-30.0)
    times = stance_times(gait, leg)
    feet = np.array([foot_targets(gait, SQUARE, t, steering)[leg] for t in times])
    np.testing.assert_allclose(feet[:, 2], -70.0, atol=1e-9)  # on the ground
    rest = np.array([0.8 * SQUARE[leg, 0], 0.8 * SQUARE[leg, 1]])
    np.testing.assert_allclose(feet[0, :2], rest + 0.5 * np.array([80.0, -30.0]), atol=1e-9)
    np.testing.assert_allclose(feet[-1, :2], rest - 0.5 * np.array([80.0, -30.0]), atol=1e-9)
    velocity = np.diff(feet[:, :2], axis=0) / np.diff(times)[:, None]
    expected = -np.array([80.0, -30.0]) * gait.freq_hz / gait.support  # mm/s, constant
    np.testing.assert_allclose(velocity, np.broadcast_to(expected, velocity.shape), rtol=1e-9)


def test_swing_peaks_at_lh_at_mid_swing_and_never_goes_below_the_ground() -> None:
    gait = Gait(support=0.55, lh_mm=35.0, z_mm=60.0, lx=-0.3, ls=4.0)
    phases = np.linspace(0.0, 1.0, 20001)
    rise, _ = hermite(rise_knots(gait), phases)
    assert rise.max() == pytest.approx(35.0, abs=1e-9)
    assert phases[np.argmax(rise)] == pytest.approx(0.55 + 0.45 / 2, abs=1e-4)
    assert rise.min() >= -1e-12
    t_peak = (0.55 + 0.45 / 2) / gait.freq_hz  # leg 1 (phase 0) at mid-swing
    assert foot_targets(gait, SQUARE, t_peak)[0, 2] == pytest.approx(35.0 - 60.0, abs=1e-9)
    step, _ = hermite(step_knots(gait), 0.55 + 0.45 / 2)
    assert float(step) == pytest.approx(-0.3)  # and passes the raised locus lX


def test_legs_are_offset_by_their_phases() -> None:
    gait = Gait(phases=(0.25, 0.6, 0.9), freq_hz=1.3, dx_mm=40.0, support=0.7)
    same = np.tile(SQUARE[:1], (4, 1))  # identical rest tips: legs differ by phase only
    for t in np.linspace(0.0, 2.0, 23):
        feet = foot_targets(gait, same, t)
        for leg, p in enumerate(gait.leg_phases()):
            np.testing.assert_allclose(
                feet[leg], foot_targets(gait, same, t + p / gait.freq_hz)[0], atol=1e-9)
    np.testing.assert_allclose(leg_phase(gait, 0.0), [0.0, 0.25, 0.6, 0.9])


@settings(max_examples=50, deadline=None)
@given(gait=gaits, t=st.floats(0.0, 10.0))
def test_posture_is_as_set_when_standing(gait: Gait, t: float) -> None:
    """No steering: the feet sit at (x·x₀, y·y₀, rise − z), on the ground during support."""
    feet = foot_targets(gait, SQUARE, t, Steering())
    np.testing.assert_allclose(feet[:, 0], gait.x * SQUARE[:, 0], atol=1e-9)
    np.testing.assert_allclose(feet[:, 1], gait.y * SQUARE[:, 1], atol=1e-9)
    rise, _ = hermite(rise_knots(gait), leg_phase(gait, t))
    np.testing.assert_allclose(feet[:, 2], rise - gait.z_mm, atol=1e-9)


def test_turning_rotates_the_rest_points_about_the_body_centre() -> None:
    gait = Gait(x=1.0, y=1.0)
    dtheta = 0.4
    for t in np.linspace(0.0, 0.5, 11):
        feet = foot_targets(gait, SQUARE, t, Steering(dtheta_rad=dtheta))
        step, _ = hermite(step_knots(gait), leg_phase(gait, t))
        np.testing.assert_allclose(np.hypot(feet[:, 0], feet[:, 1]),
                                   np.hypot(SQUARE[:, 0], SQUARE[:, 1]), rtol=1e-12)
        turned = np.arctan2(feet[:, 1], feet[:, 0]) - np.arctan2(SQUARE[:, 1], SQUARE[:, 0])
        np.testing.assert_allclose(np.angle(np.exp(1j * turned)), step * dtheta, atol=1e-12)


def test_default_steering_is_the_gait_forward_step() -> None:
    gait = Gait(dx_mm=-45.0)
    np.testing.assert_array_equal(foot_targets(gait, SQUARE, 0.3),
                                  foot_targets(gait, SQUARE, 0.3, Steering(dx_mm=-45.0)))
    with pytest.raises(ValueError):
        foot_targets(gait, SQUARE[:3], 0.0)


def test_legs_sort_counter_clockwise_from_front_left() -> None:
    shuffled = SQUARE[[3, 1, 0, 2]]
    assert leg_order(shuffled).tolist() == [2, 1, 3, 0]
    hexa = [[math.cos(a), math.sin(a)] for a in np.radians([300, 0, 60, 180, 120, 240])]
    assert leg_order(hexa).tolist() == [1, 2, 4, 3, 5, 0]


# --- the checkpoint steering law ----------------------------------------------------------

def test_heading_error_is_wrapped_and_signed_counter_clockwise() -> None:
    assert heading_error([0, 0], 0.0, [0, 100]) == pytest.approx(math.pi / 2)
    assert heading_error([0, 0], 0.0, [0, -100]) == pytest.approx(-math.pi / 2)
    assert heading_error([100, 0], math.pi / 2, [0, 0]) == pytest.approx(math.pi / 2)
    assert heading_error([0, 0], 3.0, [100, -1]) == pytest.approx(-3.0 - 0.01, abs=1e-4)


def test_facing_the_target_ramps_dx_geometrically_to_dx_max() -> None:
    gains = SteeringGains(max_turn_rad=0.8, kt=0.7, dx_max_mm=60.0)
    cmd = Steering()
    for k in range(1, 20):
        cmd = steer(cmd, 0.0, gains)
        assert cmd.dx_mm == pytest.approx(60.0 * (1 - 0.6**k))
        assert cmd.dtheta_rad == 0.0 and cmd.dy_mm == 0.0


def test_turn_filters_the_error_and_saturates_at_max_turn() -> None:
    gains = SteeringGains(max_turn_rad=0.3, kt=0.5, dx_max_mm=50.0)
    cmd = steer(Steering(), 0.2, gains)
    assert cmd.dtheta_rad == pytest.approx(0.4 * 0.5 * 0.2)
    assert cmd.dx_mm == pytest.approx(0.4 * 50.0 * math.cos(0.2))
    for _ in range(30):
        cmd = steer(cmd, -3.0, gains)
    assert cmd.dtheta_rad == -0.3  # clamped
    assert cmd.dx_mm == 0.0  # target behind: no forward step (max(0, ·))


def test_steering_parameters_are_range_checked() -> None:
    assert steering_from_values({"kt": 2.0}, 60.0) == SteeringGains(0.8, 2.0, 60.0)
    with pytest.raises(ParameterError, match="'maxTurn'"):
        steering_from_values({"maxTurn": 3.5}, 60.0)


def test_steering_law_drives_a_kinematic_walker_through_every_checkpoint() -> None:
    """Unicycle model of a walking body: v = dx·f, ω = dθ·f (a stride advances dx, turns dθ)."""
    freq, dt = 2.0, 0.02
    gains = SteeringGains(max_turn_rad=0.8, kt=0.7, dx_max_mm=100.0)
    pos, yaw, cmd, index = np.zeros(2), 0.0, Steering(), 0
    ts, xy = [0.0], [pos.copy()]
    for k in range(1, 1001):
        index = next_waypoint(index, pos)
        if index == len(WAYPOINTS_MM):
            break
        cmd = steer(cmd, heading_error(pos, yaw, WAYPOINTS_MM[index]), gains)
        yaw += cmd.dtheta_rad * freq * dt
        pos = pos + cmd.dx_mm * freq * dt * np.array([math.cos(yaw), math.sin(yaw)])
        ts.append(k * dt)
        xy.append(pos.copy())
    assert index == len(WAYPOINTS_MM)
    n = len(ts)
    score = checkpoint_score(
        Trajectory.from_arrays(ts, xy, np.zeros(n), np.zeros(n)), with_energy=False)
    assert score.terms["left"] == 0
    assert score.score == pytest.approx(score.terms["duration_s"])
    assert score.score < 20.0


@settings(max_examples=30, deadline=None)
@given(gait=gaits, t=st.floats(0.0, 5.0))
def test_foot_targets_repeat_every_stride(gait: Gait, t: float) -> None:
    np.testing.assert_allclose(foot_targets(gait, SQUARE, t),
                               foot_targets(gait, SQUARE, t + 1.0 / gait.freq_hz), atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(gait=gaits, t=st.floats(0.0, 10.0), dy=st.floats(-100.0, 100.0))
def test_foot_targets_agree_with_the_hermite_basis_evaluation(gait: Gait, t: float,
                                                              dy: float) -> None:
    """foot_targets uses power-basis coefficients; hermite() the Hermite basis."""
    feet = foot_targets(gait, SQUARE, t, Steering(dx_mm=gait.dx_mm, dy_mm=dy))
    step, _ = hermite(step_knots(gait), leg_phase(gait, t))
    rise, _ = hermite(rise_knots(gait), leg_phase(gait, t))
    np.testing.assert_allclose(feet[:, 0], gait.x * SQUARE[:, 0] + step * gait.dx_mm, atol=1e-8)
    np.testing.assert_allclose(feet[:, 1], gait.y * SQUARE[:, 1] + step * dy, atol=1e-8)
    np.testing.assert_allclose(feet[:, 2], rise - gait.z_mm, atol=1e-8)
