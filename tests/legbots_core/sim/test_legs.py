"""The batched IK's fast kernels compute the same numbers as plain numpy, bit for bit.

:mod:`legbots_core.sim.legs` calls numpy's kernels behind the public wrappers
and rearranges the frame rotation of its FK; scores must not move by a bit for
it. The oracle here is the plain-numpy transcription it replaced
(``np.einsum``, ``np.linalg.solve``, ``np.clip``, ``np.cross``'s formula, the
two column updates written out), run on the same legs and targets.
"""

from __future__ import annotations

import numpy as np
import pytest

from legbots_core.robot import CompiledRobot
from legbots_core.robot.kinematics import leg_chain
from legbots_core.sim.legs import LegGroup, fk_batch, group_legs, ik_batch

Array = np.ndarray


def plain_fk(origins: Array, tip: Array, q: Array) -> tuple[Array, Array, Array]:
    n_legs, n = q.shape
    c, s = np.cos(q), np.sin(q)
    axes, orig = np.empty((n_legs, n, 3)), np.empty((n_legs, n, 3))
    t = origins[:, 0].copy()
    for k in range(n):
        if k:
            t = t @ origins[:, k]
        c0, c1 = t[:, :, 0].copy(), t[:, :, 1].copy()
        t[:, :, 0] = c0 * c[:, k, None] + c1 * s[:, k, None]
        t[:, :, 1] = c1 * c[:, k, None] - c0 * s[:, k, None]
        axes[:, k], orig[:, k] = t[:, :3, 2], t[:, :3, 3]
    return axes, orig, np.einsum("lij,lj->li", t[:, :3, :3], tip) + t[:, :3, 3]


def plain_cross(a: Array, b: Array) -> Array:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def plain_ik(g: LegGroup, targets: Array, q0: Array, tol_mm: float = 1e-3, max_iter: int = 10,
             stall: float = 0.01) -> Array:
    q = np.clip(q0, g.lower, g.upper)
    lam = np.eye(q.shape[1])
    axes, orig, tips = plain_fk(g.origins, g.tip, q)
    e = targets - tips
    err = np.einsum("li,li->l", e, e)
    for _ in range(max_iter):
        if float(err.max()) <= tol_mm**2:
            break
        jac = plain_cross(axes, tips[:, None, :] - orig)
        jtj = np.einsum("lki,lmi->lkm", jac, jac) + lam
        step = np.linalg.solve(jtj, np.einsum("lki,li->lk", jac, e)[..., None])[..., 0]
        cand = np.clip(q + step, g.lower, g.upper)
        a2, o2, t2 = plain_fk(g.origins, g.tip, cand)
        e2 = targets - t2
        err2 = np.einsum("li,li->l", e2, e2)
        better = err2 < err
        if not better.all():
            w = np.flatnonzero(~better)
            half = np.clip(q[w] + 0.5 * step[w], g.lower[w], g.upper[w])
            a3, o3, t3 = plain_fk(g.origins[w], g.tip[w], half)
            e3 = targets[w] - t3
            err3 = np.einsum("li,li->l", e3, e3)
            ok3 = err3 < err[w]
            if ok3.any():
                u = w[ok3]
                cand[u], a2[u], o2[u], t2[u], e2[u], err2[u] = (
                    half[ok3], a3[ok3], o3[ok3], t3[ok3], e3[ok3], err3[ok3])
                better[u] = True
        if not better.any() or bool(np.all(err - err2 <= stall * err)):
            q[better] = cand[better]
            break
        q[better], axes[better], orig[better] = cand[better], a2[better], o2[better]
        tips[better], e[better], err[better] = t2[better], e2[better], err2[better]
    return q


@pytest.fixture(scope="module")
def group(robot: CompiledRobot) -> LegGroup:
    (g,) = group_legs([leg_chain(robot, i) for i in range(len(robot.legs))])
    return g


def test_fk_is_plain_numpys_bit_for_bit(group: LegGroup) -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(group.lower - 0.5, group.upper + 0.5)
        for got, want in zip(fk_batch(group, q), plain_fk(group.origins, group.tip, q),
                             strict=True):
            assert got.shape == want.shape
            assert np.ascontiguousarray(got).tobytes() == want.tobytes()


def test_ik_is_plain_numpys_bit_for_bit_on_a_tracked_path(group: LegGroup) -> None:
    """Warm-started ticks, reachable and unreachable targets, joint limits, half steps."""
    rng = np.random.default_rng(4)
    _, _, tips = fk_batch(group, np.zeros(group.lower.shape))
    q_fast = q_plain = np.zeros(group.lower.shape)
    at_limits = 0
    for k in range(300):
        scale = 5.0 if k < 150 else 80.0  # small moves, then jumps out of reach
        targets = tips + rng.normal(0.0, scale, tips.shape)
        q_fast = ik_batch(group, targets, q_fast)
        q_plain = plain_ik(group, targets, q_plain)
        assert q_fast.tobytes() == q_plain.tobytes(), k
        at_limits += bool(np.any(q_fast == group.upper) or np.any(q_fast == group.lower))
    assert at_limits > 10  # the path did press against the joint limits
