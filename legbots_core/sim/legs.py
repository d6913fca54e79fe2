"""Batched leg kinematics for the 50 Hz control loop.

The per-leg functions of :mod:`legbots_core.robot.kinematics` are the reference;
this module runs the same damped-least-squares IK on every leg at once (legs
grouped by their number of joints), so one iteration costs a fixed number of
numpy calls whatever the number of legs. Warm-started from the previous tick's
angles, a few iterations reach sub-micrometre error on a smooth gait.

The controller runs the same algorithm compiled (:func:`dls_kernel`, the C
extension ``legbots_core.sim._ikkernel``; docs/ik.md), which defines ``ik = "dls"``;
:func:`ik_batch` stays as its oracle in the tests and the benchmarks. The gait's foot
targets are compiled there too (:func:`feet_kernel`, bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from legbots_core.gait import Gait, foot_plan
from legbots_core.robot.kinematics import LegChain
from legbots_core.sim._ikkernel import Feet, Kernel

Array = NDArray[np.float64]

DAMPING_MM = 1.0
"""λ of the controller's IK, mm."""
TOL_MM = 1e-3
"""The controller's IK stops when every leg's tip is this close to its target, mm."""
MAX_ITER = 10
"""Iterations per controller tick at most."""
STALL = 0.01
"""The IK stops when no leg reduces its squared error by this fraction."""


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
        pair: origins, tip, lower and upper stacked twice (2L legs): the IK's full and
            half steps in one FK call.
    """

    legs: tuple[int, ...]
    joints: NDArray[np.intp]
    origins: Array
    tip: Array
    lower: Array
    upper: Array
    pair: tuple[Array, Array, Array, Array] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pair", tuple(np.concatenate((a, a)) for a in (
            self.origins, self.tip, self.lower, self.upper)))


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
    # Right-multiplying a frame by Rz(q) turns columns 0 and 1 and keeps the rest:
    # [c0, c1] <- [c0, c1]·cos q + [c1, c0]·[sin q, −sin q], that is c0·cos + c1·sin
    # and c1·cos − c0·sin with the same roundings (x + (−y) is x − y exactly).
    c = np.cos(q)[:, :, None, None]
    s = np.sin(q)[:, :, None, None] * _SIGNS
    frames = np.empty((n_legs, n, 3, 2))  # [..., 0] the joint axes, [..., 1] the origins
    t = origins[:, 0]
    for k in range(n):
        t = t.copy() if k == 0 else t @ origins[:, k]  # a new array: edited in place below
        cols = t[:, :, :2]
        cols[...] = cols * c[:, k] + t[:, :, 1::-1] * s[:, k]
        frames[:, k] = t[:, :3, 2:]
    tips = _einsum("lij,lj->li", t[:, :3, :3], tip)
    tips += t[:, :3, 3]
    return frames[..., 0], frames[..., 1], tips


_SIGNS = np.array([1.0, -1.0])


def _cross(a: Array, b: Array) -> Array:
    """a × b over the last axis (3), as ``np.cross`` computes it (a₁b₂ − a₂b₁, ...)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out[..., 2])
    return out


def _clip(x: Array, lower: Array, upper: Array) -> Array:
    """``np.clip(x, lower, upper)`` for lower ≤ upper (the same numbers, NaN kept)."""
    out = np.maximum(x, lower)
    return np.minimum(out, upper, out=out)


def _sq(e: Array) -> Array:
    """(L,) squared norms of the rows of (L, 3) e, as ``einsum("li,li->l")``."""
    out: Array = _einsum("li,li->l", e, e)
    return out


def ik_batch(g: LegGroup, targets_mm: Array, q0: Array, damping_mm: float = DAMPING_MM,
             tol_mm: float = TOL_MM, max_iter: int = MAX_ITER, stall: float = STALL) -> Array:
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

    The loop runs at 50 Hz on a handful of legs, where numpy's Python-level
    wrappers cost more than the arithmetic: it calls the kernels behind
    ``np.einsum``, ``np.linalg.solve`` and ``np.clip`` directly and reads small
    boolean arrays as Python lists. The numbers are the same (the tests compare
    it bit for bit with the plain numpy version).
    """
    lower, upper = g.lower, g.upper
    q = _clip(q0, lower, upper)
    n = q.shape[1]
    lam = damping_mm**2 * np.eye(n)
    tol2 = tol_mm**2
    axes, orig, tips = fk_batch(g, q)
    e = targets_mm - tips
    err = _sq(e)
    n_legs, paired = q.shape[0], False
    for _ in range(max_iter):
        if _max(err) <= tol2:
            break
        jac = _cross(axes, (tips[:, None, :] - orig))            # (L, n, 3) rows = J columns
        jtj = _einsum("lki,lmi->lkm", jac, jac)
        jtj += lam
        jte = _einsum("lki,li->lk", jac, e)
        step = _solve(jtj, jte)
        if paired:  # the full and the half step of every leg in one FK call
            p_origins, p_tip, p_lower, p_upper = g.pair
            both = _clip(np.concatenate((q + step, q + 0.5 * step)), p_lower, p_upper)
            ab, ob, tb = _fk(p_origins, p_tip, both)
            cand, a2, o2, t2 = both[:n_legs], ab[:n_legs], ob[:n_legs], tb[:n_legs]
        else:
            cand = _clip(q + step, lower, upper)
            a2, o2, t2 = fk_batch(g, cand)
        e2 = targets_mm - t2
        err2 = _sq(e2)
        better = err2 < err
        better_l = better.tolist()
        if not all(better_l):
            # The legs whose full step did not help try half of it (every leg's
            # arithmetic is its own, so a subset or a doubled stack computes the same
            # numbers). Once a tick has needed a half step, its next iterations compute
            # the half steps with the full ones.
            worse = np.array([i for i, b in enumerate(better_l) if not b], dtype=np.intp)
            if paired:
                rows = worse + n_legs
                half, a3, o3, t3 = both[rows], ab[rows], ob[rows], tb[rows]
            else:
                half = _clip(q[worse] + 0.5 * step[worse], lower[worse], upper[worse])
                a3, o3, t3 = _fk(g.origins[worse], g.tip[worse], half)
                paired = True
            e3 = targets_mm[worse] - t3
            err3 = _sq(e3)
            ok3 = err3 < err[worse]
            if any(ok3.tolist()):
                use = worse[ok3]
                cand[use], a2[use], o2[use] = half[ok3], a3[ok3], o3[ok3]
                t2[use], e2[use], err2[use] = t3[ok3], e3[ok3], err3[ok3]
                better[use] = True
            better_l = better.tolist()
        if not any(better_l) or all((err - err2 <= stall * err).tolist()):
            q[better] = cand[better]
            break
        if all(better_l):
            q, axes, orig, tips, e, err = cand, a2, o2, t2, e2, err2
        else:
            q[better], axes[better], orig[better] = cand[better], a2[better], o2[better]
            tips[better], e[better], err[better] = t2[better], e2[better], err2[better]
    return q


def dls_kernel(groups: Sequence[LegGroup], damping_mm: float = DAMPING_MM,
               tol_mm: float = TOL_MM, max_iter: int = MAX_ITER, stall: float = STALL) -> Kernel:
    """:func:`ik_batch` on every group in one compiled call (docs/ik.md, The IK kernel).

    ``kernel.solve(q, targets_mm)`` reads the warm start from ``q`` ((n_joints,)
    float64, the robot's joint vector), writes the angles back into it in place and
    returns the number of iterations run (summed over the groups); ``targets_mm``
    is (n_legs, 3), the robot's legs in order. Each group runs :func:`ik_batch`'s
    algorithm with its own stopping rule, the groups one after the other, as
    ``q[g.joints] = ik_batch(g, targets_mm[list(g.legs)], q[g.joints])`` for each.

    It is not bit-identical to :func:`ik_batch`: numpy's stacked products and its
    LAPACK solve sum in another order, and which one depends on the BLAS build and
    on the CPU it dispatches to at run time. The kernel's arithmetic is fixed by its
    source: plain loops in one summation order under strict floating point (setup.py
    ``STRICT_FP``: no fused multiply-adds, no fast-math), so every machine of a
    cluster computes the same angles, hence the same scores; only libm's sin and cos
    may round differently on another libm. It is the one definition the evaluations
    use (``SimSettings.ik = "dls"``); the tests hold the two within 1e-9 rad and the
    same iteration count, but for the stopping rule's knife edge (a leg at
    rounding-level error flipping the group's stall test; docs/ik.md).
    """
    return Kernel(np.concatenate([g.origins.reshape(-1, 4, 4) for g in groups]),
                  np.concatenate([g.tip for g in groups]),
                  np.concatenate([g.lower.ravel() for g in groups]),
                  np.concatenate([g.upper.ravel() for g in groups]),
                  np.concatenate([g.joints.ravel() for g in groups]).astype(np.int64),
                  np.concatenate([np.full(len(g.legs), g.joints.shape[1]) for g in groups])
                  .astype(np.int64),
                  np.array([i for g in groups for i in g.legs], dtype=np.int64),
                  np.cumsum([0] + [len(g.legs) for g in groups]).astype(np.int64),
                  damping_mm, tol_mm, max_iter, stall)


def feet_kernel(gait: Gait, rest_tips_mm: Array) -> Feet:
    """:func:`legbots_core.gait.foot_targets` of one gait and robot, compiled.

    ``feet.at(out, t_s, dx_mm, dy_mm, dtheta_rad)`` writes
    ``foot_targets(gait, rest_tips_mm, t_s, Steering(dx_mm, dy_mm, dtheta_rad))`` into
    ``out`` ((n_legs, 3) float64), bit for bit: the same IEEE operations in the same
    order on the same per-gait constants (:func:`legbots_core.gait.foot_plan`), sin and
    cos by libm as numpy's are on the machines the tests run on. numpy's ~30 calls
    cost more than the IK kernel itself at every tick (docs/ik.md, Speed).
    """
    if rest_tips_mm.ndim != 2 or rest_tips_mm.shape[0] != gait.n_legs:
        raise ValueError(f"rest_tips_mm must be ({gait.n_legs}, 2|3), got {rest_tips_mm.shape}")
    knot_phase, inv_h, coef, offsets = foot_plan(gait)
    tips = np.asarray(rest_tips_mm, dtype=np.float64)
    c = np.ascontiguousarray
    return Feet(c(knot_phase), c(inv_h), c(coef), c(offsets), gait.x * tips[:, 0],
                gait.y * tips[:, 1], gait.freq_hz, gait.z_mm)


def _max(x: Array) -> float:
    """``float(x.max())`` (NaN if any is NaN)."""
    return float(np.maximum.reduce(x))


def _solve_public(a: Array, b: Array) -> Array:
    """(L, n) x of a x = b for (L, n, n) a and (L, n) b, by ``np.linalg.solve``."""
    out: Array = np.linalg.solve(a, b[..., None])[..., 0].astype(np.float64, copy=False)
    return out


_einsum: Callable[..., Any] = np.einsum
_solve: Callable[[Array, Array], Array] = _solve_public
try:  # the kernels behind np.einsum (optimize=False) and np.linalg.solve
    from numpy._core._multiarray_umath import c_einsum  # type: ignore[import-not-found]
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - another numpy layout: the public functions
    pass
else:
    def _solve_kernel(a: Array, b: Array) -> Array:
        """:func:`_solve_public` by its LAPACK gufunc (the wrapper's checks cost more
        than the solve; JᵀJ + λ²I is never singular)."""
        out: Array = _umath_linalg.solve1(a, b, signature="dd->d")
        return out

    _einsum, _solve = c_einsum, _solve_kernel
