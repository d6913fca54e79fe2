"""Batched leg kinematics for the 50 Hz control loop.

The per-leg functions of :mod:`legbots_core.robot.kinematics` are the reference;
this module runs the same damped-least-squares IK on every leg at once (legs
grouped by their number of joints), so one iteration costs a fixed number of
numpy calls whatever the number of legs. Warm-started from the previous tick's
angles, a few iterations reach sub-micrometre error on a smooth gait.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from legbots_core.robot.kinematics import LegChain

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LegGroup:
    """Legs sharing a joint count n, stacked.

    Attributes:
        legs: indices of the legs in the robot's leg order.
        joints: (L, n) robot joint indices.
        origins: (L, n, 4, 4) joint origins (see LegChain), mm.
        tip: (L, 3) tips in their last link frames, mm.
        lower: (L, n) IK lower bounds, rad.
        upper: (L, n) IK upper bounds, rad.
    """

    legs: tuple[int, ...]
    joints: NDArray[np.intp]
    origins: Array
    tip: Array
    lower: Array
    upper: Array


def group_legs(chains: Sequence[LegChain]) -> list[LegGroup]:
    """Stack the chains by joint count."""
    by_n: dict[int, list[int]] = {}
    for i, c in enumerate(chains):
        by_n.setdefault(c.dof, []).append(i)
    return [LegGroup(tuple(ids), np.array([chains[i].joints for i in ids], dtype=np.intp),
                     np.array([chains[i].origins for i in ids]),
                     np.array([chains[i].tip_mm for i in ids]),
                     np.array([chains[i].lower_rad for i in ids]),
                     np.array([chains[i].upper_rad for i in ids])) for ids in by_n.values()]


def fk_batch(g: LegGroup, q: Array) -> tuple[Array, Array, Array]:
    """Joint axes (L, n, 3), joint origins (L, n, 3) and tips (L, 3), base frame, mm."""
    return _fk(g.origins, g.tip, q)


def _fk(origins: Array, tip: Array, q: Array) -> tuple[Array, Array, Array]:
    """:func:`fk_batch` on stacked origins (L, n, 4, 4) and tips (L, 3), any subset of legs."""
    n_legs, n = q.shape
    c, s = np.cos(q), np.sin(q)
    axes = np.empty((n_legs, n, 3))
    orig = np.empty((n_legs, n, 3))
    t = origins[:, 0].copy()  # the identity times the first origin, exactly
    for k in range(n):
        if k:
            t = t @ origins[:, k]  # a new array: safe to edit in place below
        # Right-multiplying by Rz(q): columns 0 and 1 turn, the rest stays.
        c0 = t[:, :, 0].copy()
        c1 = t[:, :, 1].copy()
        t[:, :, 0] = c0 * c[:, k, None] + c1 * s[:, k, None]
        t[:, :, 1] = c1 * c[:, k, None] - c0 * s[:, k, None]
        axes[:, k] = t[:, :3, 2]
        orig[:, k] = t[:, :3, 3]
    tips = np.einsum("lij,lj->li", t[:, :3, :3], tip) + t[:, :3, 3]
    return axes, orig, tips


def _cross(a: Array, b: Array) -> Array:
    """a × b over the last axis (3), as ``np.cross`` computes it (a₁b₂ − a₂b₁, ...)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def ik_batch(g: LegGroup, targets_mm: Array, q0: Array, damping_mm: float = 1.0,
             tol_mm: float = 1e-3, max_iter: int = 10, stall: float = 0.01) -> Array:
    """Damped least squares on every leg of a group at once, with joint clamping.

    Args:
        g: the legs.
        targets_mm: (L, 3) tip targets, base frame, mm.
        q0: (L, n) warm start, rad.
        damping_mm: λ of (JᵀJ + λ²I) Δq = Jᵀe.
        tol_mm: stop when every leg's error is below this.
        max_iter: iteration bound (a warm-started tracker: the next tick goes on).
        stall: stop when no leg reduces its squared error by this fraction
            (unreachable targets converge slowly to the closest point).

    Returns:
        (L, n) angles within the IK ranges, rad. A leg whose step does not
        reduce its error keeps its previous angles (the step is halved once).
    """
    q = np.clip(q0, g.lower, g.upper)
    n = q.shape[1]
    lam = damping_mm**2 * np.eye(n)
    axes, orig, tips = fk_batch(g, q)
    e = targets_mm - tips
    err = np.einsum("li,li->l", e, e)
    for _ in range(max_iter):
        if float(err.max()) <= tol_mm**2:
            break
        jac = _cross(axes, (tips[:, None, :] - orig))            # (L, n, 3) rows = J columns
        jtj = np.einsum("lki,lmi->lkm", jac, jac) + lam
        jte = np.einsum("lki,li->lk", jac, e)
        step = np.linalg.solve(jtj, jte[..., None])[..., 0]
        cand = np.clip(q + step, g.lower, g.upper)
        a2, o2, t2 = fk_batch(g, cand)
        e2 = targets_mm - t2
        err2 = np.einsum("li,li->l", e2, e2)
        better = err2 < err
        if not better.all():
            # The legs whose full step did not help try half of it (only those: every
            # leg's arithmetic is its own, so a subset computes the same numbers).
            worse = np.flatnonzero(~better)
            half = np.clip(q[worse] + 0.5 * step[worse], g.lower[worse], g.upper[worse])
            a3, o3, t3 = _fk(g.origins[worse], g.tip[worse], half)
            e3 = targets_mm[worse] - t3
            err3 = np.einsum("li,li->l", e3, e3)
            ok3 = err3 < err[worse]
            if ok3.any():
                use = worse[ok3]
                cand[use], a2[use], o2[use] = half[ok3], a3[ok3], o3[ok3]
                t2[use], e2[use], err2[use] = t3[ok3], e3[ok3], err3[ok3]
                better[use] = True
        if not better.any() or bool(np.all(err - err2 <= stall * err)):
            q[better] = cand[better]
            break
        if better.all():
            q, axes, orig, tips, e, err = cand, a2, o2, t2, e2, err2
        else:
            q[better], axes[better], orig[better] = cand[better], a2[better], o2[better]
            tips[better], e[better], err[better] = t2[better], e2[better], err2[better]
    return q
