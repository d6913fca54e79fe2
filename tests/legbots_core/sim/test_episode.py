"""Evaluations: determinism, failure statuses, frames and recordings, the batched IK."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legbots_core.params import ParameterError
from legbots_core.robot import CompiledRobot
from legbots_core.robot.kinematics import fk, ik_dls, leg_chain
from legbots_core.scores import PENALTIES, Status
from legbots_core.sim.episode import SimSettings, TaskError, _instability, simulate, task
from legbots_core.sim.legs import group_legs, ik_batch
from legbots_core.sim.world import PhysicsSettings
from tests.legbots_core.sim.conftest import TOY_GAIT

FAST = SimSettings(physics=PhysicsSettings(backlash=False))

SCRIPT = """
import json, tomllib
from legbots_core.robot import compile_robot, parse_robot
from legbots_core.sim.episode import simulate, task
from tests.legbots_core.robot.toy import REGISTRY, TOY_ROBOT
r = compile_robot(parse_robot(tomllib.loads(TOY_ROBOT), "toy.toml"), REGISTRY)
res = simulate(r, %r, task("walk", 1.0))
print(json.dumps({"score": res.score.hex(), "terms": {k: v.hex() for k, v in res.terms.items()}}))
"""


def test_an_evaluation_is_bit_identical_in_another_process(robot: CompiledRobot) -> None:
    here = simulate(robot, TOY_GAIT, task("walk", 1.0))
    out = subprocess.run([sys.executable, "-c", SCRIPT % (TOY_GAIT,)], capture_output=True,
                         text=True, timeout=300, check=True)
    there = json.loads(out.stdout.strip().splitlines()[-1])
    assert there["score"] == here.score.hex()
    assert there["terms"] == {k: v.hex() for k, v in here.terms.items()}


@pytest.mark.parametrize(("limits", "code"), [
    ({"max_speed_m_s": 0.005}, 2.0),   # the base moving faster than this
    ({"max_height_m": 0.001}, 1.0),    # the base higher than this ("flying off")
])
def test_an_unstable_simulation_is_a_status_not_an_exception(robot: CompiledRobot,
                                                             limits: dict, code: float) -> None:
    """The detector stops the run early with status unstable and a penalty graded by how
    early it blew up (the fraction of the 2 s episode that was simulated)."""
    res = simulate(robot, TOY_GAIT, task("walk", 2.0),
                   SimSettings(physics=PhysicsSettings(backlash=False), **limits))
    assert res.status is Status.UNSTABLE
    assert res.terms["sim_time_s"] < 2.0
    assert res.score == PENALTIES[Status.UNSTABLE] + 1e9 * (1 - res.terms["sim_time_s"] / 2.0)
    assert res.terms["unstable_code"] == code


def test_a_walk_returns_every_term(robot: CompiledRobot) -> None:
    res = simulate(robot, TOY_GAIT, task("walk", 1.0), FAST)
    assert res.status is Status.OK
    for k in ("x_mm", "y_mm", "duration_s", "energy_nms", "impulse_ns", "speed_mm_s"):
        assert np.isfinite(res.terms[k])
    assert res.terms["duration_s"] == pytest.approx(1.0)
    assert res.terms["energy_nms"] > 0


def test_frames_and_recording_follow_the_control_rate(robot: CompiledRobot) -> None:
    frames: list[tuple[float, np.ndarray]] = []
    res = simulate(robot, TOY_GAIT, task("walk", 0.5), FAST,
                   on_frame=lambda t, p: frames.append((t, p.copy())), record=True)
    assert res.recording is not None
    assert len(frames) == 25 == len(res.recording.t_s)
    assert frames[-1][0] == pytest.approx(0.5)
    assert frames[0][1].shape == (len(robot.links), 7)
    assert np.allclose(res.recording.link_poses[-1], frames[-1][1])
    assert np.allclose(np.linalg.norm(frames[-1][1][:, 3:], axis=1), 1.0)
    feet = res.recording.feet  # a walk: every foot is down at times, and up at others
    assert feet.shape == (25, len(robot.tips)) and feet.any(axis=0).all()
    assert not feet.all(axis=0).any()


def test_a_frame_gate_passes_the_frames_it_wants_and_changes_nothing(
        robot: CompiledRobot) -> None:
    every: list[tuple[float, np.ndarray]] = []
    asked: list[float] = []
    gated: list[tuple[float, np.ndarray]] = []

    def every_third(t: float) -> bool:
        asked.append(t)
        return len(asked) % 3 == 0

    full = simulate(robot, TOY_GAIT, task("walk", 0.5), FAST,
                    on_frame=lambda t, p: every.append((t, p.copy())))
    part = simulate(robot, TOY_GAIT, task("walk", 0.5), FAST,
                    on_frame=lambda t, p: gated.append((t, p.copy())), frame_due=every_third)
    assert len(asked) == len(every) == 25 and [t for t, _ in every] == asked
    assert [t for t, _ in gated] == asked[2::3]
    for (t, p), (t_full, p_full) in zip(gated, every[2::3], strict=True):
        assert t == t_full
        np.testing.assert_array_equal(p, p_full)
    assert (part.score, part.status, part.terms) == (full.score, full.status, full.terms)


def test_checkpoint_runs_stop_at_the_duration_without_reaching_all(robot: CompiledRobot) -> None:
    res = simulate(robot, {**TOY_GAIT, "maxTurn": 1.0, "kt": 1.0}, task("checkpoints", 1.0),
                   FAST)
    assert res.status is Status.OK
    assert res.terms["left"] >= 1 and res.score >= 1e6
    assert res.terms["sim_time_s"] == pytest.approx(1.0)


def test_bad_gait_input_is_rejected_before_simulating(robot: CompiledRobot) -> None:
    with pytest.raises(ParameterError, match="freq"):
        simulate(robot, {"freq": 9.0}, task("walk", 1.0))
    with pytest.raises(ParameterError, match="speed"):
        simulate(robot, {"speed": 1.0}, task("walk", 1.0))
    with pytest.raises(TaskError, match="swim"):
        task("swim")


def test_batched_ik_agrees_with_the_per_leg_reference(robot: CompiledRobot) -> None:
    chains = [leg_chain(robot, i) for i in range(len(robot.legs))]
    (group,) = group_legs(chains)
    rng = np.random.default_rng(5)
    for _ in range(10):
        q_true = rng.uniform(group.lower, group.upper)
        targets = np.array([fk(c, q) for c, q in zip(chains, q_true, strict=True)])
        q0 = np.clip(q_true + rng.normal(0, 0.05, q_true.shape), group.lower, group.upper)
        got = ik_batch(group, targets, q0, max_iter=60, stall=0.0, tol_mm=1e-6)
        ref = np.array([ik_dls(c, t, q) for c, t, q in zip(chains, targets, q0, strict=True)])
        tips = np.array([fk(c, q) for c, q in zip(chains, got, strict=True)])
        assert np.abs(tips - targets).max() < 1e-3
        assert np.all(got >= group.lower) and np.all(got <= group.upper)
        ref_tips = np.array([fk(c, q) for c, q in zip(chains, ref, strict=True)])
        assert np.abs(ref_tips - targets).max() < 1e-3
        assert np.abs(tips - ref_tips).max() < 0.5


def _instability_as_written(pos: np.ndarray, v: np.ndarray, contact_n: float,
                            s: SimSettings) -> str:
    """The checks in their first form (numpy all the way): the oracle of the float path."""
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(v)) and np.isfinite(contact_n)):
        return "nan"
    if abs(pos[2]) > s.max_height_m or np.hypot(pos[0], pos[1]) > 100 * s.max_height_m:
        return "flying"
    if float(np.linalg.norm(v)) > s.max_speed_m_s:
        return "speed"
    if contact_n > s.max_contact_n:
        return "contacts"
    return ""


_coord = st.one_of(st.floats(-300.0, 300.0), st.sampled_from([np.nan, np.inf, -np.inf, 0.0]),
                   st.sampled_from([141.42135623730951, 200.0, 100.0, 11.547005383792516,
                                    2.0, 20.0 / 3 ** 0.5]))


@settings(max_examples=400, deadline=None)
@given(pos=st.tuples(_coord, _coord, _coord), v=st.tuples(_coord, _coord, _coord),
       contact_n=st.one_of(st.floats(0.0, 2e4), st.just(np.nan)))
def test_the_instability_checks_decide_as_numpy_does(pos: tuple[float, float, float],
                                                     v: tuple[float, float, float],
                                                     contact_n: float) -> None:
    """Values on and about every limit (r = 200 m, 2 m, |v| = 20 m/s, on a diagonal too)."""
    s = SimSettings()
    p, w = np.array(pos), np.array(v)
    assert _instability(p, w, contact_n, s) == _instability_as_written(p, w, contact_n, s)
