"""Scores on synthetic trajectories, against closed forms and their ordering properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from legbots_core.errors import LegbotsError
from legbots_core.scores import (
    OK_SCORE_BOUND,
    PENALTIES,
    SCORES,
    STAGE,
    WALK_BOUND,
    WAYPOINTS_MM,
    ScoreError,
    Status,
    Trajectory,
    checkpoint_score,
    get_score,
    next_waypoint,
    out_of_range_score,
    penalized,
    penalty,
    reach_samples,
    walk_score,
)

RATE_HZ = 1000.0


def straight(x_mm: float, y_mm: float = 0.0, duration_s: float = 6.0, energy: float = 2.0,
             impulse: float = 0.0, start: tuple[float, float] = (0.0, 0.0)) -> Trajectory:
    """Uniform straight motion from ``start`` by (x, y); energy and impulse grow linearly."""
    t = np.linspace(0.0, duration_s, 301)
    f = t / duration_s
    xy = np.array(start) + f[:, None] * np.array([x_mm, y_mm])
    return Trajectory.from_arrays(t, xy, energy * f, impulse * f)


def polyline(points: list[tuple[float, float]], speed_mm_s: float, energy_rate: float = 1.0,
             impulse_rate: float = 0.0, tail_s: float = 0.0) -> Trajectory:
    """Walk through ``points`` at constant speed, sampled at 1 kHz, then stand ``tail_s``."""
    pts = np.array(points, dtype=np.float64)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1] / speed_mm_s + tail_s
    t = np.linspace(0.0, total, math.ceil(total * RATE_HZ) + 1)  # ends exactly at the end
    s = np.minimum(t * speed_mm_s, arc[-1])
    xy = np.stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])], axis=1)
    return Trajectory.from_arrays(t, xy, energy_rate * t, impulse_rate * t)


# --- walk forward -------------------------------------------------------------------------

def test_distance_score_is_the_crawl_factor_over_duration_times_distance() -> None:
    r = walk_score(straight(300.0, impulse=0.5), with_energy=False)
    assert r.status is Status.OK
    assert r.score == pytest.approx((1 + 0.5**4) / (6.0 * 300.0), rel=1e-9)
    assert r.terms["x_mm"] == pytest.approx(300.0)
    assert r.terms["speed_mm_s"] == pytest.approx(50.0)
    assert r.terms["crawl_factor"] == pytest.approx(1.0625)


def test_distance_energy_score_multiplies_by_the_energy() -> None:
    traj = straight(250.0, y_mm=-40.0, energy=3.5, impulse=1.2, start=(100.0, 20.0))
    r = walk_score(traj, with_energy=True)
    assert r.score == pytest.approx(3.5 * (1 + 1.2**4) / (6.0 * 250.0), rel=1e-9)
    assert r.terms["y_mm"] == pytest.approx(-40.0)
    assert r.terms["energy_nms"] == pytest.approx(3.5)


def test_walking_backwards_is_never_rewarded() -> None:
    worst_forward = walk_score(straight(1e-3, impulse=50.0, energy=100.0), with_energy=True)
    backward = walk_score(straight(-300.0), with_energy=True)
    standing = walk_score(straight(0.0), with_energy=True)
    assert worst_forward.score < WALK_BOUND <= standing.score < backward.score < OK_SCORE_BOUND
    assert backward.score == pytest.approx(WALK_BOUND + 300.0, rel=1e-9)


@settings(max_examples=200, deadline=None)
@given(x1=st.floats(-1e4, 1e4), x2=st.floats(-1e4, 1e4), c=st.floats(0.0, 30.0),
       e=st.floats(1e-3, 100.0), energy=st.booleans())
@example(x1=0.0, x2=2.2250738585072014e-308, c=0.0, e=1.0, energy=False)  # 1/x near 1e308
def test_walk_score_decreases_with_distance(x1: float, x2: float, c: float, e: float,
                                            energy: bool) -> None:
    lo, hi = sorted((x1, x2))
    s_lo = walk_score(straight(lo, impulse=c, energy=e), with_energy=energy).score
    s_hi = walk_score(straight(hi, impulse=c, energy=e), with_energy=energy).score
    assert s_hi <= s_lo
    assert 0.0 <= s_hi < OK_SCORE_BOUND


@settings(max_examples=200, deadline=None)
@given(x=st.floats(1.0, 1e4), c1=st.floats(0.0, 30.0), c2=st.floats(0.0, 30.0),
       e1=st.floats(1e-3, 100.0), e2=st.floats(1e-3, 100.0))
def test_walk_score_grows_with_contacts_and_energy(x: float, c1: float, c2: float, e1: float,
                                                   e2: float) -> None:
    (c_lo, c_hi), (e_lo, e_hi) = sorted((c1, c2)), sorted((e1, e2))
    best = walk_score(straight(x, impulse=c_lo, energy=e_lo), with_energy=True).score
    worst = walk_score(straight(x, impulse=c_hi, energy=e_hi), with_energy=True).score
    assert best <= worst


def test_walk_score_is_continuous_at_zero_displacement() -> None:
    before = walk_score(straight(-1e-9), with_energy=False).score
    after = walk_score(straight(1e-15), with_energy=False).score
    assert after == pytest.approx(WALK_BOUND, rel=1e-5)
    assert before == pytest.approx(WALK_BOUND, rel=1e-12)


# --- checkpoints --------------------------------------------------------------------------

def test_all_waypoints_reached_scores_the_time_to_reach_the_last_one() -> None:
    """Through every waypoint at 200 mm/s: each is reached 100 mm before the walker is on it."""
    path = [(0.0, 0.0), *WAYPOINTS_MM]
    speed, impulse_rate = 200.0, 0.05
    traj = polyline(path, speed, energy_rate=0.3, impulse_rate=impulse_rate, tail_s=1.0)
    length = 500 + 500 + 300 + math.hypot(800, 500)
    t_finish = (length - 100.0) / speed
    r = checkpoint_score(traj, with_energy=False)
    assert r.terms["reached"] == 4 and r.terms["left"] == 0 and r.terms["distance_mm"] == 0
    assert r.terms["duration_s"] == pytest.approx(t_finish, abs=2.0 / RATE_HZ)
    crawl = 1 + (impulse_rate * r.terms["duration_s"]) ** 4
    assert r.score == pytest.approx(r.terms["duration_s"] * crawl, rel=1e-9)
    with_energy = checkpoint_score(traj, with_energy=True)
    assert with_energy.score == pytest.approx(
        r.terms["duration_s"] ** 2 * 0.3 * crawl, rel=1e-9)
    times = [traj.t_s[i] for i in reach_samples(traj)]
    expected = [(a - 100.0) / speed for a in (500, 1000, 1300, length)]
    np.testing.assert_allclose(times, expected, atol=2.0 / RATE_HZ)


def test_partial_run_scores_waypoints_left_and_the_distance_to_the_current_one() -> None:
    traj = polyline([(0, 0), (500, 0), (300, 200)], 250.0)  # passes waypoint 1, ends aside
    r = checkpoint_score(traj, with_energy=True)
    expected_distance = math.hypot(500 - 300, 500 - 200)
    assert r.terms["reached"] == 1 and r.terms["left"] == 3
    assert r.terms["distance_mm"] == pytest.approx(expected_distance)
    assert r.score == pytest.approx(3 * STAGE + expected_distance, rel=1e-9)


def test_standing_still_scores_four_stages_plus_the_first_distance() -> None:
    r = checkpoint_score(straight(0.0, duration_s=15.0), with_energy=False)
    assert r.terms["reached"] == 0
    assert r.score == pytest.approx(4 * STAGE + 500.0, rel=1e-9)


def test_waypoints_count_only_in_order() -> None:
    traj = polyline([(0, 0), (500, 500), (500, 0)], 300.0)  # second first, then first
    r = checkpoint_score(traj, with_energy=False)
    assert r.terms["reached"] == 1  # (500, 0) at the end; (500, 500) was too early
    assert r.score == pytest.approx(3 * STAGE + 500.0, rel=1e-9)


def test_waypoints_are_relative_to_the_start() -> None:
    a = polyline([(0, 0), (500, 0), (500, 450)], 200.0)
    shifted = a.xy_mm + np.array([1234.0, -987.0])
    b = Trajectory.from_arrays(a.t_s, shifted, a.energy_nms, a.impulse_ns)
    assert checkpoint_score(a, with_energy=False) == checkpoint_score(b, with_energy=False)


def test_next_waypoint_agrees_with_the_trajectory_reading() -> None:
    traj = polyline([(0.0, 0.0), *WAYPOINTS_MM], 300.0)
    index, seen = 0, []
    for k, xy in enumerate(traj.xy_mm):
        new = next_waypoint(index, xy)
        seen += [k] * (new - index)
        index = new
    assert index == 4 and seen == reach_samples(traj)


def reaching(count: int, miss_mm: float, impulse: float) -> Trajectory:
    """Pass the first ``count`` waypoints, then jump to ``miss_mm`` beside the next one."""
    walked = polyline([(0.0, 0.0), *WAYPOINTS_MM[:count]], 400.0) if count else None
    t = list(walked.t_s) if walked else [0.0]
    xy = [tuple(p) for p in walked.xy_mm] if walked else [(0.0, 0.0)]
    if count < len(WAYPOINTS_MM):
        wx, wy = WAYPOINTS_MM[count]
        t.append(t[-1] + 1.0)
        xy.append((wx, wy - miss_mm))
    n = len(t)
    return Trajectory.from_arrays(t, xy, np.linspace(0, 5, n), np.linspace(0, impulse, n))


@settings(max_examples=100, deadline=None)
@given(c1=st.floats(0.0, 1e3), c2=st.floats(0.0, 1e3), d1=st.floats(101.0, 1e7),
       d2=st.floats(101.0, 1e7), r1=st.integers(0, 4), r2=st.integers(0, 4),
       energy=st.booleans())
def test_one_more_waypoint_always_pays(c1: float, c2: float, d1: float, d2: float, r1: int,
                                       r2: int, energy: bool) -> None:
    """More waypoints reached beats fewer, whatever the distances and the crawling."""
    a = checkpoint_score(reaching(r1, d1, c1), with_energy=energy)
    b = checkpoint_score(reaching(r2, d2, c2), with_energy=energy)
    assert (a.terms["reached"], b.terms["reached"]) == (r1, r2)
    if r1 < r2:
        assert b.score < a.score
    assert max(a.score, b.score) < 5 * STAGE


def test_closer_to_the_current_waypoint_is_better() -> None:
    scores = [checkpoint_score(reaching(2, d, 3.0), with_energy=False).score
              for d in (150.0, 400.0, 2000.0)]
    assert scores[0] < scores[1] < scores[2]
    assert scores[0] == pytest.approx(2 * STAGE + 150.0, rel=1e-6)


# --- statuses and the registry ------------------------------------------------------------

def test_penalties_exceed_every_ok_score_and_stay_below_out_of_range() -> None:
    assert set(PENALTIES) == {Status.UNSTABLE, Status.INFEASIBLE, Status.TIMEOUT, Status.FAILED}
    worst_unstable = penalty(Status.UNSTABLE, completed=0.0)
    worst_infeasible = penalty(Status.INFEASIBLE, depth_mm=math.inf)
    assert penalty(Status.UNSTABLE, completed=1.0) > OK_SCORE_BOUND
    assert worst_unstable < penalty(Status.INFEASIBLE, depth_mm=0.0)
    assert worst_infeasible < penalty(Status.TIMEOUT) < penalty(Status.FAILED)
    assert out_of_range_score(0.0) > penalty(Status.FAILED)
    r = penalized(Status.UNSTABLE, {"t_stop_s": 1.2}, completed=0.2)
    assert r.score == penalty(Status.UNSTABLE, completed=0.2) and r.terms == {"t_stop_s": 1.2}
    with pytest.raises(ValueError):
        penalized(Status.OK)


@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_an_unstable_run_that_lasted_longer_ranks_better(a: float, b: float) -> None:
    pa, pb = (penalty(Status.UNSTABLE, completed=c) for c in (a, b))
    assert PENALTIES[Status.UNSTABLE] <= min(pa, pb) and max(pa, pb) < PENALTIES[Status.INFEASIBLE]
    if a < b:  # resolution at 3e9 is 5e-7: differences below it may tie
        assert pa >= pb
    assert penalty(Status.UNSTABLE, completed=0.1) > penalty(Status.UNSTABLE, completed=0.9)


@given(st.floats(0.0, 1e12), st.floats(0.0, 1e12))
def test_a_deeper_self_intersection_ranks_worse(a: float, b: float) -> None:
    pa, pb = (penalty(Status.INFEASIBLE, depth_mm=d) for d in (a, b))
    assert PENALTIES[Status.INFEASIBLE] <= min(pa, pb) and max(pa, pb) < PENALTIES[Status.TIMEOUT]
    if a < b:
        assert pa <= pb
    assert penalty(Status.INFEASIBLE, depth_mm=13.7) == PENALTIES[Status.INFEASIBLE] + 13.7


@pytest.mark.parametrize(("status", "figures"), [
    (Status.UNSTABLE, {}), (Status.UNSTABLE, {"completed": 1.5}),
    (Status.UNSTABLE, {"completed": math.nan}), (Status.INFEASIBLE, {}),
    (Status.INFEASIBLE, {"depth_mm": -1.0}), (Status.INFEASIBLE, {"depth_mm": math.nan})])
def test_a_graded_penalty_needs_its_figure(status: Status, figures: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        penalty(status, **figures)


def test_status_values_are_their_names() -> None:
    assert [s.value for s in Status] == ["ok", "unstable", "infeasible", "timeout", "failed"]
    assert Status("unstable") is Status.UNSTABLE


def test_registry_lists_the_four_scores_and_rejects_unknown_names() -> None:
    assert set(SCORES) == {"distance", "distance-energy", "checkpoints", "checkpoints-energy"}
    traj = straight(120.0, duration_s=6.0)
    assert get_score("distance")(traj) == walk_score(traj, with_energy=False)
    with pytest.raises(ScoreError, match="unknown score 'run'") as info:
        get_score("run")
    assert isinstance(info.value, LegbotsError)


def test_trajectory_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match="xy_mm"):
        Trajectory.from_arrays([0.0, 1.0], [[0.0, 0.0]], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="non-decreasing"):
        Trajectory.from_arrays([1.0, 0.0], [[0, 0], [1, 1]], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="positive duration"):
        walk_score(Trajectory.from_arrays([0.0], [[0, 0]], [0.0], [0.0]), with_energy=False)
