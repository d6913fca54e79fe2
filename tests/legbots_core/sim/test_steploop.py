"""The C step loop against the Python loop it replaces, bit for bit (docs/sim-speed.md).

The oracle is the episode's own Python loop (``LEGBOTS_PURE_PYTHON=1``) and, for the
servo model alone, ServoBank.step and servo_step: the scores, every term, the recorded
trajectory (link poses, joint angles, feet) and the servo state must be equal (==).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components import corpus
from legbots_core.robot import CompiledRobot
from legbots_core.scores import Status
from legbots_core.servo import ServoBank, ServoParams, ServoState, servo_step
from legbots_core.sim import steploop
from legbots_core.sim.episode import EvalResult, SimSettings, Task, simulate, task
from legbots_core.sim.world import PhysicsSettings, World
from tests.legbots_core.sim.conftest import TOY_GAIT
from tests.legbots_core.sim.test_infeasible import DEEP

ONE_S = task("walk", 1.0)


@pytest.fixture
def pure_python(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setenv(steploop.PURE_PYTHON_ENV, "1")
    yield


def both(robot: CompiledRobot, gait: Mapping[str, float] | None, the_task: Task,
         s: SimSettings) -> tuple[EvalResult, EvalResult]:
    """(Python loop, C loop) results of the same recorded evaluation."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(steploop.PURE_PYTHON_ENV, "1")
        py = simulate(robot, gait, the_task, s, record=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv(steploop.PURE_PYTHON_ENV, raising=False)
        c = simulate(robot, gait, the_task, s, record=True)
    return py, c


def assert_identical(py: EvalResult, c: EvalResult) -> None:
    assert c.status is py.status
    assert c.score == py.score or (math.isnan(c.score) and math.isnan(py.score))
    assert dict(c.terms) == dict(py.terms)
    assert py.recording is not None and c.recording is not None
    for name in ("t_s", "link_poses", "joint_rad", "target_rad", "feet"):
        a, b = getattr(py.recording, name), getattr(c.recording, name)
        assert a.shape == b.shape and np.array_equal(a, b), name


def test_the_c_loop_is_available(robot: CompiledRobot) -> None:
    """The build made the extension and it binds to this pybullet (else every comparison
    below would compare the Python loop with itself)."""
    with World(robot, PhysicsSettings()) as w:
        ids = w.loop_ids()
        assert steploop.python_reason(ids) == ""
        assert steploop.c_loop(ids, ServoBank(ServoParams(), np.zeros(w.n_joints)),
                               1e-3) is not None


@pytest.mark.parametrize("backlash", [False, True])
@pytest.mark.parametrize("rid", ["r01", "r04", "r13"])
def test_corpus_walks_are_bit_identical(rid: str, backlash: bool) -> None:
    spec = corpus.load(rid)
    py, c = both(corpus.compile(spec), dict(spec.gait), ONE_S,
                 SimSettings(physics=PhysicsSettings(backlash=backlash)))
    assert py.status is Status.OK
    assert py.terms["energy_nms"] > 0.0
    assert_identical(py, c)


def test_the_torque_braking_rule_and_checkpoints_are_bit_identical(robot: CompiledRobot) -> None:
    s = SimSettings(servo=ServoParams(brake_on_torque=True))
    assert_identical(*both(robot, TOY_GAIT, task("checkpoints", 1.0), s))


def test_an_unstable_run_is_bit_identical(robot: CompiledRobot) -> None:
    py, c = both(robot, TOY_GAIT, task("walk", 2.0),
                 SimSettings(physics=PhysicsSettings(backlash=False), max_speed_m_s=0.005))
    assert py.status is Status.UNSTABLE
    assert_identical(py, c)


def test_a_crawl_with_self_contacts_is_bit_identical(robot: CompiledRobot) -> None:
    """A posture inside the body, the check off: self-collision forces every step."""
    py, c = both(robot, DEEP, task("walk", 0.5), SimSettings(max_start_overlap_mm=None))
    assert py.terms["impulse_ns"] > 0.0
    assert_identical(py, c)


def test_the_python_loop_is_used_when_forced(robot: CompiledRobot, pure_python: None) -> None:
    with World(robot, PhysicsSettings()) as w:
        bank = ServoBank(ServoParams(), np.zeros(w.n_joints))
        assert steploop.c_loop(w.loop_ids(), bank, 1e-3) is None
        assert steploop.python_reason(w.loop_ids()) == "LEGBOTS_PURE_PYTHON=1"
    assert simulate(robot, TOY_GAIT, task("walk", 0.1)).status is Status.OK


def test_the_verification_rejects_a_wrong_client(robot: CompiledRobot) -> None:
    with World(robot, PhysicsSettings()) as w, World(robot, PhysicsSettings()) as other:
        ids = w.loop_ids()
        bank = ServoBank(ServoParams(), np.zeros(w.n_joints))
        for bad in (dataclasses.replace(ids, client=-1),
                    dataclasses.replace(ids, client=1023),  # never connected
                    dataclasses.replace(ids, client=10**6),  # beyond pybullet's table
                    dataclasses.replace(ids, n_bodies=ids.n_bodies + 1),
                    dataclasses.replace(ids, n_body_joints=ids.n_body_joints - 1)):
            assert steploop.verify(bad) != ""
            assert steploop.c_loop(bad, bank, 1e-3) is None
        # Another live world's client passes (it holds the same robot), a closed one does not.
        assert steploop.verify(dataclasses.replace(ids, client=other.loop_ids().client)) == ""
        loop = steploop.c_loop(ids, bank, 1e-3)
        assert loop is not None
    with pytest.raises(steploop.StepLoopError, match="closed"):
        loop.run(1, np.zeros(w.n_joints), 0.0)


def test_the_client_table_is_found_in_pybullets_symbols(robot: CompiledRobot) -> None:
    with World(robot, PhysicsSettings()) as w:
        path = w.loop_ids().pybullet_path
    syms = steploop.elf_symbols(path, [steploop.CLIENT_TABLE, steploop.PROBE])
    assert syms[steploop.CLIENT_TABLE][1] == 1024 * 8  # MAX_PHYSICS_CLIENTS handles


# ---- the servo model alone --------------------------------------------------------------

SPECIAL = st.sampled_from([0.0, -0.0, math.inf, -math.inf, math.nan, 1e-300, -1e-300,
                           4.0 * math.pi, -4.0 * math.pi])
VALUE = st.one_of(st.floats(-50.0, 50.0), SPECIAL, st.floats(allow_nan=True))


def c_servo(bank: ServoBank, theta: np.ndarray, target: np.ndarray) -> np.ndarray:
    omega, prev, abs_sum = bank.state_arrays()
    c = bank.constants()
    out = steploop._steploop.servo(theta, target, omega, prev, abs_sum,
                                   brake_on_torque=bank.params.brake_on_torque, **c)
    return np.frombuffer(out, dtype=np.float64)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal values with equal signs of zero, NaN where NaN.

    A NaN's sign and payload are not compared: IEEE 754 leaves them to the
    implementation, and numpy itself gives NaNs of either sign for the same
    operation depending on the array's length (its SIMD and scalar loops pick
    different operands), so no loop could be held to them.
    """
    real = ~np.isnan(a)
    return bool(np.array_equal(a, b, equal_nan=True)
                and np.array_equal(np.signbit(a[real]), np.signbit(b[real])))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(VALUE, VALUE, VALUE, VALUE), min_size=1, max_size=12),
       st.booleans(), st.integers(1, 3))
def test_the_c_servo_is_servo_bank_step(rows: list[tuple[float, float, float, float]],
                                        brake_on_torque: bool, steps: int) -> None:
    """From the same state (ω, θ_prev, Σ|τ| drawn too), step after step: the same torques
    and the same state, to the bit, whatever the inputs (NaN, ±∞, ±0)."""
    a = np.array(rows, dtype=np.float64)
    params = ServoParams(brake_on_torque=brake_on_torque)
    py, c = ServoBank(params, a[:, 2]), ServoBank(params, a[:, 2])
    for bank in (py, c):
        omega, _, abs_sum = bank.state_arrays()
        omega[:] = a[:, 3]
        abs_sum[:] = np.abs(a[:, 0])
    ref = ServoState(a[:, 3].copy(), a[:, 2].copy(), np.abs(a[:, 0]))
    for k in range(steps):
        theta, target = a[:, 0] + k * 0.01, np.ascontiguousarray(a[:, 1])
        with np.errstate(all="ignore"):  # ∞ − ∞ and the like: NaN, as intended
            want = py.step(theta, target).copy()
            got = c_servo(c, theta, target)
            ref, ref_tau = servo_step(params, ref, theta, target)
        assert same_bits(got, want)
        assert np.array_equal(got, ref_tau, equal_nan=True)
        for x, y in zip(c.state_arrays(), py.state_arrays(), strict=True):
            assert same_bits(x, y)
