"""The compiled controller (``legbots_core.sim._ikkernel``) against its oracles.

Its foot targets (``Feet``) are ``gait.foot_targets`` bit for bit. Its IK (``Kernel``)
is held to ``legs.ik_batch``: the IK kernel is the definition of ``ik = "dls"``
(docs/ik.md): it runs ik_batch's
algorithm in plain loops in one fixed summation order, so it cannot be bit-identical
to numpy's stacked products and LAPACK solve. The tests hold it to ik_batch within
1e-9 rad per solve and to the same number of iterations, on the legs of every corpus
robot, on gait paths, random reachable targets with warm starts, joint limits and
non-finite targets. The one allowed exception is the stopping rule's knife edge: a leg
whose squared error is at rounding level (below ``ROUNDING_MM2``) "improves" by a
coin flip, which decides whether the whole group stops or iterates once more.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components import corpus
from legbots_core.gait import Gait, Steering, foot_targets, gait_from_values
from legbots_core.robot import CompiledRobot
from legbots_core.robot.kinematics import leg_chain
from legbots_core.sim import _ikkernel
from legbots_core.sim.episode import Controller
from legbots_core.sim.legs import (
    MAX_ITER,
    LegGroup,
    dls_kernel,
    feet_kernel,
    fk_batch,
    group_legs,
    ik_batch,
)

Array = np.ndarray
TOL_RAD = 1e-9
ROUNDING_MM2 = 1e-20
"""A leg this close (squared, mm²) to its target is at rounding level: 1e-10 mm."""


@functools.cache
def _robot(rid: str) -> CompiledRobot:
    return corpus.compile(corpus.load(rid))


@functools.cache
def _controller(rid: str) -> Controller:
    spec = corpus.load(rid)
    robot = _robot(rid)
    return Controller(robot, gait_from_values(len(robot.legs), spec.gait))


def numpy_solve(groups: list[LegGroup], q: Array, targets: Array, **kw: float) -> Array:
    """The Controller's former IK: ik_batch on every group (the oracle)."""
    out = q.copy()
    for g in groups:
        out[g.joints] = ik_batch(g, targets[list(g.legs)], out[g.joints], **kw)  # type: ignore[arg-type]
    return out


def kernel_solve(c: Controller, q: Array, targets: Array, max_iter: int = MAX_ITER) -> Array:
    out = q.copy()
    c.kernel.solve(out, targets, max_iter)
    return out


def _count(f: Callable[[int], Array]) -> int:
    """Iterations that changed anything: the smallest m whose result is final's."""
    final = f(MAX_ITER).tobytes()
    return next(m for m in range(MAX_ITER + 1) if f(m).tobytes() == final)


def _sq_errors(c: Controller, q: Array, targets: Array) -> Array:
    out = np.empty(len(targets))
    for g in c.groups:
        _, _, tips = fk_batch(g, q[g.joints])
        out[list(g.legs)] = ((targets[list(g.legs)] - tips) ** 2).sum(axis=1)
    return out


def _agree_or_knife_edge(c: Controller, q0: Array, targets: Array) -> bool:
    """True when the kernel agrees with ik_batch (angles and iterations); False on a
    knife edge (a leg at rounding level, and the iterations both ran agreeing). Fails
    the test on any other disagreement."""
    got, want = kernel_solve(c, q0, targets), numpy_solve(c.groups, q0, targets)
    n_got = _count(lambda m: kernel_solve(c, q0, targets, m))
    n_want = _count(lambda m: numpy_solve(c.groups, q0, targets, max_iter=m))
    if np.max(np.abs(got - want)) <= TOL_RAD and n_got == n_want:
        return True
    rounding = min(_sq_errors(c, got, targets).min(), _sq_errors(c, want, targets).min())
    assert rounding < ROUNDING_MM2, (np.max(np.abs(got - want)), n_got, n_want, rounding)
    # the edge only decides whether the group iterates on: the iterations both ran agree
    m = min(n_got, n_want)
    both = kernel_solve(c, q0, targets, m) - numpy_solve(c.groups, q0, targets, max_iter=m)
    assert np.max(np.abs(both)) <= TOL_RAD, (m, n_got, n_want)
    return False


@pytest.mark.parametrize("rid", corpus.ids())
def test_kernel_is_ik_batch_on_the_gait_path(rid: str) -> None:
    """Every corpus robot's default gait, warm-started tick after tick as in an episode."""
    c = _controller(rid)
    q = np.zeros(len(c.robot.joints))
    agreed = 0
    n_ticks = 40
    for k in range(n_ticks):
        feet = foot_targets(c.gait, c.rest_mm, 0.1 * k)  # 0.1 s apart: larger moves
        agreed += _agree_or_knife_edge(c, q, feet)
        c.kernel.solve(q, feet)
    # Not vacuous: most ticks agree outright (19-40 of 40 across the corpus on an AMD EPYC,
    # where numpy's rounding differs from the machine the test was written on; fewest for the
    # octopod r15, whose tick is a knife edge when any of its eight legs is).
    assert agreed >= n_ticks // 4, agreed


@pytest.mark.parametrize("rid", corpus.ids())
def test_kernel_is_ik_batch_on_random_reachable_targets(rid: str) -> None:
    """Targets at random angles within the IK ranges, warm starts near and far, some
    outside the ranges (clamped first)."""
    c = _controller(rid)
    rng = np.random.default_rng(int(rid[1:]))
    agreed = 0
    for k in range(20):
        q_target, feet = np.zeros(len(c.robot.joints)), np.empty((len(c.robot.legs), 3))
        for g in c.groups:
            qt = rng.uniform(g.lower, g.upper)
            feet[list(g.legs)] = fk_batch(g, qt)[2]
            q_target[g.joints] = qt
        q0 = q_target + rng.normal(0.0, 0.05 if k % 2 else 0.6, q_target.shape)
        agreed += _agree_or_knife_edge(c, q0, feet)
    assert agreed >= 15


def test_every_corpus_leg_type_is_covered() -> None:
    """The corpus's joint counts per leg, as the tests above saw them (2 and 3)."""
    dofs = {g.joints.shape[1] for rid in corpus.ids() for g in _controller(rid).groups}
    assert dofs == {2, 3}


@settings(max_examples=60, deadline=None)
@given(rid=st.sampled_from(["r01", "r03", "r04", "r15", "r18"]),
       seed=st.integers(0, 2**32 - 1), spread=st.floats(0.0, 1.5),
       reach=st.floats(0.0, 1.3))
def test_kernel_properties(rid: str, seed: int, spread: float, reach: float) -> None:
    """Within the ranges, never worse than the (clamped) warm start, repeatable.

    Targets are scaled about the body centre by ``reach`` (beyond 1: out of reach).
    """
    c = _controller(rid)
    rng = np.random.default_rng(seed)
    q_target, feet = np.zeros(len(c.robot.joints)), np.empty((len(c.robot.legs), 3))
    for g in c.groups:
        qt = rng.uniform(g.lower, g.upper)
        feet[list(g.legs)] = fk_batch(g, qt)[2] * reach
        q_target[g.joints] = qt
    q0 = q_target + rng.normal(0.0, spread, q_target.shape)
    got = kernel_solve(c, q0, feet)
    clamped = q0.copy()
    for g in c.groups:
        lo, hi = g.lower.ravel(), g.upper.ravel()
        j = g.joints.ravel()
        assert np.all((got[j] >= lo) & (got[j] <= hi))
        clamped[j] = np.clip(q0[j], lo, hi)
    assert np.all(_sq_errors(c, got, feet) <= _sq_errors(c, clamped, feet))
    assert kernel_solve(c, q0, feet).tobytes() == got.tobytes()  # no state between calls


def test_warm_start_at_the_solution_takes_no_step() -> None:
    c = _controller("r01")
    (g,) = c.groups
    q = np.zeros(len(c.robot.joints))
    q[g.joints] = 0.5 * (g.lower + g.upper) + 0.1
    feet = np.empty((len(c.robot.legs), 3))
    feet[list(g.legs)] = fk_batch(g, q[g.joints])[2]
    out = q.copy()
    assert c.kernel.solve(out, feet) == 0
    assert out.tobytes() == q.tobytes()


def test_warm_start_outside_the_ranges_is_clamped_as_ik_batch_does() -> None:
    c = _controller("r04")
    (g,) = c.groups
    q0 = np.full(len(c.robot.joints), 9.0)
    q0[1::2] = -9.0
    feet = foot_targets(c.gait, c.rest_mm, 0.0)
    got = kernel_solve(c, q0, feet, 0)
    assert got[g.joints].tobytes() == np.clip(q0[g.joints], g.lower, g.upper).tobytes()
    assert np.max(np.abs(kernel_solve(c, q0, feet) - numpy_solve(c.groups, q0, feet))) <= TOL_RAD


def test_joint_limits_hold_and_the_kernel_presses_against_them() -> None:
    """Targets far out of reach: the legs stretch to their limits, as ik_batch's do."""
    c = _controller("r01")
    (g,) = c.groups
    feet = foot_targets(c.gait, c.rest_mm, 0.0) * 5.0
    got = kernel_solve(c, np.zeros(len(c.robot.joints)), feet)
    want = numpy_solve(c.groups, np.zeros(len(c.robot.joints)), feet)
    q = got[g.joints]
    assert np.all((q >= g.lower) & (q <= g.upper))
    assert np.any((q == g.lower) | (q == g.upper))
    assert np.max(np.abs(got - want)) <= TOL_RAD


@pytest.mark.parametrize("bad", [[0], [1, 3], [0, 1, 2, 3]])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_targets_as_ik_batch(bad: list[int], value: float) -> None:
    """A leg with a NaN or infinite target keeps its clamped warm start; the others
    are solved (the group then runs to max_iter: its error is never within tol)."""
    c = _controller("r01")
    (g,) = c.groups
    feet = foot_targets(c.gait, c.rest_mm, 0.3)
    feet[bad, 1] = value
    q0 = np.full(len(c.robot.joints), 0.1)
    q0[0] = 5.0
    got = kernel_solve(c, q0, feet)
    want = numpy_solve(c.groups, q0, feet)
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(got - want)) <= TOL_RAD
    for leg in bad:
        j = g.joints[g.legs.index(leg)]
        assert got[j].tobytes() == np.clip(q0[j], g.lower[leg], g.upper[leg]).tobytes()


def test_the_controller_runs_the_kernel(robot: CompiledRobot) -> None:
    """Controller.targets is the kernel on foot_targets, warm-started (the toy robot)."""
    gait = gait_from_values(len(robot.legs), {"z": 40.0, "dx": 40.0, "freq": 1.5})
    c = Controller(robot, gait)
    q = np.zeros(len(robot.joints))
    for t in (0.0, 0.02, 0.04, 0.5):
        got = c.targets(t)
        c.kernel.solve(q, foot_targets(gait, c.rest_mm, t))
        assert got.tobytes() == q.tobytes()


def test_groups_with_other_joint_counts_run_one_after_the_other(robot: CompiledRobot) -> None:
    """Two groups (2 joints and 1: every other chain cut short): each is ik_batch."""
    chains = [leg_chain(robot, i) for i in range(len(robot.legs))]
    short = [c if i % 2 else dataclasses.replace(
        c, joints=c.joints[:1], origins=c.origins[:1], lower_rad=c.lower_rad[:1],
        upper_rad=c.upper_rad[:1]) for i, c in enumerate(chains)]
    groups = group_legs(short)
    assert len(groups) == 2
    kernel = dls_kernel(groups)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q0 = rng.uniform(-0.5, 0.5, len(robot.joints))
        feet = np.empty((len(chains), 3))
        for g in groups:
            feet[list(g.legs)] = fk_batch(g, rng.uniform(g.lower, g.upper))[2]
        got = q0.copy()
        kernel.solve(got, feet)
        assert np.max(np.abs(got - numpy_solve(groups, q0, feet))) <= TOL_RAD


def _args(c: Controller) -> list[Array]:
    g = c.groups[0]
    return [g.origins.reshape(-1, 4, 4).copy(), g.tip.copy(), g.lower.ravel().copy(),
            g.upper.ravel().copy(), g.joints.ravel().astype(np.int64),
            np.full(len(g.legs), g.joints.shape[1], dtype=np.int64),
            np.array(g.legs, dtype=np.int64), np.array([0, len(g.legs)], dtype=np.int64)]


@pytest.mark.parametrize("i, bad", [
    (0, lambda a: a[:, :3]), (0, lambda a: a.reshape(-1, 16)), (1, lambda a: a[:, :2]),
    (2, lambda a: a[1:]), (3, lambda a: a[:, None]), (4, lambda a: a[1:]),
    (5, lambda a: a + 1), (5, lambda a: a * 0), (5, lambda a: a * 0 + 9), (6, lambda a: a - 9),
    (7, lambda a: a[:1]), (7, lambda a: a[::-1].copy()), (4, lambda a: a - 99),
    (2, lambda a: a + 99.0),  # lower above upper
])
def test_bad_shapes_and_indices_raise_value_error(i: int, bad: Callable[[Array], Array]) -> None:
    args = _args(_controller("r01"))
    args[i] = np.ascontiguousarray(bad(args[i]))
    with pytest.raises(ValueError):
        _ikkernel.Kernel(*args)


def test_bad_types_raise_type_error() -> None:
    args = _args(_controller("r01"))
    with pytest.raises(TypeError):
        _ikkernel.Kernel(*args[:4], args[4].astype(np.int32), *args[5:])
    with pytest.raises(TypeError):
        _ikkernel.Kernel(args[0].astype(np.float32), *args[1:])
    with pytest.raises(TypeError):
        _ikkernel.Kernel(args[0][:, :, ::2], *args[1:])  # not contiguous


def test_solve_checks_its_arguments() -> None:
    c = _controller("r01")
    q, feet = np.zeros(len(c.robot.joints)), foot_targets(c.gait, c.rest_mm, 0.0)
    for q_bad, feet_bad in [(q[:-1], feet), (q, feet[:-1]), (q, feet[:, :2]),
                            (q[:, None], feet), (q, feet.ravel())]:
        with pytest.raises(ValueError):
            c.kernel.solve(np.ascontiguousarray(q_bad), np.ascontiguousarray(feet_bad))
    with pytest.raises(TypeError):
        c.kernel.solve(q.astype(np.float32), feet)
    with pytest.raises(TypeError):
        c.kernel.solve(q[::2], feet)
    ro = q.copy()
    ro.setflags(write=False)
    with pytest.raises(TypeError):
        c.kernel.solve(ro, feet)
    with pytest.raises(ValueError):
        c.kernel.solve(q, feet, -1)
    buf = np.zeros(len(q) + feet.size)
    with pytest.raises(ValueError):  # q and the targets overlapping
        c.kernel.solve(buf[:len(q)], buf[len(q) - 3:-3].reshape(-1, 3))
    with pytest.raises(TypeError):
        c.kernel.solve(q)  # type: ignore[call-arg]
    assert np.array_equal(q, np.zeros(len(q)))  # a refused call writes nothing


def test_an_uninitialized_or_reinitialized_kernel_refuses() -> None:
    k = _ikkernel.Kernel.__new__(_ikkernel.Kernel)
    with pytest.raises(RuntimeError):
        k.solve(np.zeros(3), np.zeros((1, 3)))
    c = _controller("r01")
    with pytest.raises(RuntimeError):
        c.kernel.__init__(*_args(c))  # type: ignore[misc]



gaits = st.builds(
    Gait,
    x=st.floats(0.0, 3.0), y=st.floats(0.0, 3.0), z_mm=st.floats(0.0, 300.0),
    freq_hz=st.floats(0.1, 4.0), lx=st.floats(-1.0, 1.0), lh_mm=st.floats(0.0, 100.0),
    ls=st.floats(0.0, 10.0), support=st.floats(0.05, 0.95), dx_mm=st.floats(-300.0, 300.0),
    phases=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=7).map(tuple),
)


@settings(max_examples=300, deadline=None)
@given(gait=gaits, t_s=st.one_of(st.floats(0.0, 20.0), st.floats(-1e3, 1e6)),
       steer=st.one_of(st.none(), st.builds(Steering, st.floats(-300.0, 300.0),
                                             st.floats(-300.0, 300.0), st.floats(-3.0, 3.0))),
       seed=st.integers(0, 2**32 - 1))
def test_feet_kernel_is_foot_targets_bit_for_bit(gait: Gait, t_s: float,
                                                 steer: Steering | None, seed: int) -> None:
    """The controller's compiled foot targets are gait.foot_targets' numbers exactly."""
    rest = np.random.default_rng(seed).normal(0.0, 150.0, (gait.n_legs, 3))
    want = foot_targets(gait, rest, t_s, steer)
    s = steer if steer is not None else Steering(gait.dx_mm)
    got = np.full((gait.n_legs, 3), np.nan)
    feet_kernel(gait, rest).at(got, t_s, s.dx_mm, s.dy_mm, s.dtheta_rad)
    assert got.tobytes() == want.tobytes()


def test_feet_kernel_on_every_corpus_gait_over_a_walk() -> None:
    for rid in corpus.ids():
        c = _controller(rid)
        got = np.empty((len(c.robot.legs), 3))
        for k in range(300):
            for steer in (Steering(c.gait.dx_mm), Steering(30.0, -10.0, 0.4)):
                c.feet.at(got, 0.02 * k, steer.dx_mm, steer.dy_mm, steer.dtheta_rad)
                want = foot_targets(c.gait, c.rest_mm, 0.02 * k, steer)
                assert got.tobytes() == want.tobytes(), (rid, k)


def test_feet_kernel_checks_its_arguments() -> None:
    c = _controller("r01")
    with pytest.raises(ValueError):
        c.feet.at(np.empty((3, 3)), 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        c.feet.at(np.empty(12), 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(TypeError):
        c.feet.at(np.empty((4, 3)), "0", 0.0, 0.0, 0.0)
    with pytest.raises(TypeError):
        c.feet.at(np.empty((4, 3)), 0.0)
    with pytest.raises(ValueError):
        feet_kernel(c.gait, c.rest_mm[:2])
    args = [np.zeros(4), np.zeros(3), np.zeros((3, 4, 2)), np.zeros(4), np.zeros(4),
            np.zeros(4)]
    for i, bad in [(0, np.zeros(3)), (1, np.zeros(4)), (2, np.zeros((3, 4))),
                   (4, np.zeros(3)), (0, np.array([0.0, 0.5, 0.2, 1.0]))]:
        with pytest.raises(ValueError):
            _ikkernel.Feet(*args[:i], bad, *args[i + 1:], 1.0, 50.0)
    assert isinstance(_ikkernel.Feet(*args, 1.0, 50.0), _ikkernel.Feet)
