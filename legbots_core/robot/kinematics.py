"""Leg kinematics: forward, inverse (two methods) and a workspace sampler.

A leg is the serial chain of revolute joints from the base to one tip (the
robot's other joints do not move it). Positions are in mm in the base frame,
angles in rad. Both inverse methods keep every angle ``IK_MARGIN_RAD`` inside
its joint range (docs/facts.md, Servo model):

- :func:`ik_stochastic`, the paper's method (docs/facts.md, Controller): rounds of 30
  random perturbations of all joints (3 of ±0.1 rad, 27 of ±0.01 rad), each
  kept when it reduces the squared tip error; stop when a round improves
  nothing. The reference (``patience`` > 1 lets it converge further).
- :func:`ik_dls`, damped least squares on the analytic Jacobian, much faster,
  and reaching the same targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from legbots_core.errors import LegbotsError
from legbots_core.robot.model import IK_MARGIN_RAD, CompiledRobot, matrix

Array = NDArray[np.float64]

ROUND_SIZE = 30
COARSE_PER_ROUND = 3
COARSE_RAD = 0.1
FINE_RAD = 0.01


@dataclass(frozen=True)
class LegChain:
    """The kinematic chain of one leg.

    Attributes:
        joints: indices of the robot's joints, base to tip.
        origins: (n, 4, 4) joint origins, each in the previous joint's child
            frame (the first in the base frame), mm.
        tip_mm: (3,) tip in the last link's frame, mm.
        lower_rad: (n,) lowest angle the IK uses (range + margin), rad.
        upper_rad: (n,) highest angle the IK uses (range − margin), rad.
    """

    joints: tuple[int, ...]
    origins: Array
    tip_mm: Array
    lower_rad: Array
    upper_rad: Array

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.joints)

    def clamp(self, q: Array) -> Array:
        """``q`` clamped into the IK's ranges."""
        return np.clip(q, self.lower_rad, self.upper_rad)


def leg_chain(robot: CompiledRobot, leg: int, margin_rad: float = IK_MARGIN_RAD) -> LegChain:
    """The chain of leg ``leg`` (an index in ``robot.legs``).

    Raises:
        LegbotsError: the leg has no joint, or a range narrower than twice the margin.
    """
    lg = robot.legs[leg]
    if not lg.joints:
        raise LegbotsError(f"{robot.name}: leg {leg} has no joint")
    origins = [matrix(robot.joints[lg.joints[0]].origin_mm)]
    for prev, k in zip(lg.joints[:-1], lg.joints[1:], strict=True):
        if robot.joints[k].parent != robot.joints[prev].child:
            raise LegbotsError(f"{robot.name}: leg {leg} is not a serial chain")
        origins.append(matrix(robot.joints[k].origin_mm))
    tip = robot.tips[lg.tip]
    lo = np.array([robot.joints[k].lower_rad for k in lg.joints]) + margin_rad
    hi = np.array([robot.joints[k].upper_rad for k in lg.joints]) - margin_rad
    if np.any(lo > hi):
        raise LegbotsError(f"{robot.name}: leg {leg} has a joint range narrower than the margin")
    return LegChain(lg.joints, np.array(origins), np.array(tip.position_mm), lo, hi)


def _frames(chain: LegChain, q: Array) -> tuple[Array, Array]:
    """Joint frames (n, 4, 4) after rotation, and the tip position (3,), base frame, mm."""
    t = np.eye(4)
    frames = np.empty((chain.dof, 4, 4))
    for k in range(chain.dof):
        c, s = np.cos(q[k]), np.sin(q[k])
        t = t @ chain.origins[k]
        rot = np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                        [0.0, 0.0, 0.0, 1.0]])
        t = t @ rot
        frames[k] = t
    tip = t[:3, :3] @ chain.tip_mm + t[:3, 3]
    return frames, tip


def fk(chain: LegChain, q: Array) -> Array:
    """Tip position (3,) in the base frame, mm, at joint angles ``q`` (n,), rad."""
    return _frames(chain, np.asarray(q, dtype=np.float64))[1]


def jacobian(chain: LegChain, q: Array) -> Array:
    """Positional Jacobian (3, n) of the tip, mm/rad: column k = z_k × (tip − o_k)."""
    frames, tip = _frames(chain, np.asarray(q, dtype=np.float64))
    return np.cross(frames[:, :3, 2], tip - frames[:, :3, 3]).T


def ik_stochastic(chain: LegChain, target_mm: Array, q0: Array, rng: np.random.Generator,
                  patience: int = 1, max_rounds: int = 100_000) -> Array:
    """The paper's stochastic iterative IK (docs/facts.md, Controller), from warm start ``q0``.

    With ``patience=1`` (the paper) a single round without improvement stops
    the search; the tip then lands within the method's resolution (measured on
    the corpus: median 0.2 mm, up to about 1 mm for 200 mm legs). A larger
    ``patience`` (consecutive idle rounds) converges further, as repeated warm
    starts on a still target do in the controller.

    Args:
        chain: the leg.
        target_mm: (3,) tip target in the base frame, mm.
        q0: (n,) starting angles, rad (clamped into range first).
        rng: seeded generator (the result depends on it).
        patience: consecutive rounds without improvement that stop the search.
        max_rounds: safety bound on the number of rounds.

    Returns:
        (n,) joint angles, rad, within the IK ranges.
    """
    target = np.asarray(target_mm, dtype=np.float64)
    q = chain.clamp(np.asarray(q0, dtype=np.float64))
    d = fk(chain, q) - target
    err = float(d @ d)
    amps = np.where(np.arange(ROUND_SIZE) < COARSE_PER_ROUND, COARSE_RAD, FINE_RAD)
    idle = 0
    for _ in range(max_rounds):
        improved = False
        for amp in amps:
            cand = chain.clamp(q + rng.uniform(-amp, amp, chain.dof))
            d = fk(chain, cand) - target
            e = float(d @ d)
            if e < err:
                q, err, improved = cand, e, True
        idle = 0 if improved else idle + 1
        if idle >= patience:
            break
    return q


def ik_dls(chain: LegChain, target_mm: Array, q0: Array, damping_mm: float = 1.0,
           tol_mm: float = 1e-5, max_iter: int = 200, restarts: int = 8) -> Array:
    """Damped least-squares IK with joint limits, from warm start ``q0``.

    Each step solves (JᵀJ + λ²I) Δq = Jᵀe with λ = ``damping_mm`` (mm, the
    error scale below which steps shrink towards Gauss–Newton) over the joints
    not held at a limit they push against (an active set), clamps, and halves
    the step while it does not reduce the error. When the warm start ends in
    a local minimum above ``tol_mm`` (joint limits make some), up to
    ``restarts`` fixed starting points spread over the ranges are tried and the
    best result kept; the result stays deterministic.

    Returns:
        (n,) joint angles, rad, within the IK ranges.
    """
    target = np.asarray(target_mm, dtype=np.float64)
    best, err = _dls(chain, target, np.asarray(q0, dtype=np.float64), damping_mm**2, tol_mm,
                     max_iter)
    if err > tol_mm**2 and restarts > 0:
        starts = np.random.default_rng(0).uniform(chain.lower_rad, chain.upper_rad,
                                                  size=(restarts, chain.dof))
        for start in starts:
            q, e = _dls(chain, target, start, damping_mm**2, tol_mm, max_iter)
            if e < err:
                best, err = q, e
            if err <= tol_mm**2:
                break
    return best


def _dls(chain: LegChain, target: Array, q0: Array, lam2: float, tol_mm: float,
         max_iter: int) -> tuple[Array, float]:
    """One damped least-squares descent; (angles, squared error mm²)."""
    q = chain.clamp(q0)
    e = target - fk(chain, q)
    err = float(e @ e)
    for _ in range(max_iter):
        if err <= tol_mm**2:
            break
        step = _dls_step(chain, q, e, lam2)
        for _ in range(20):
            cand = chain.clamp(q + step)
            ec = target - fk(chain, cand)
            ecc = float(ec @ ec)
            if ecc < err:
                break
            step *= 0.5
        else:
            break
        done = err - ecc < 1e-14 * max(err, 1.0)
        q, e, err = cand, ec, ecc
        if done:
            break
    return q, err


def _dls_step(chain: LegChain, q: Array, e: Array, lam2: float) -> Array:
    """One damped least-squares step; joints held at a limit they push against are frozen."""
    j = jacobian(chain, q)
    free = np.ones(chain.dof, dtype=bool)
    step = np.zeros(chain.dof)
    for _ in range(chain.dof):
        jf = j[:, free]
        step = np.zeros(chain.dof)
        step[free] = np.linalg.solve(jf.T @ jf + lam2 * np.eye(int(free.sum())), jf.T @ e)
        blocked = free & (((q <= chain.lower_rad) & (step < 0))
                          | ((q >= chain.upper_rad) & (step > 0)))
        if not blocked.any():
            break
        free &= ~blocked
        if not free.any():
            return np.zeros(chain.dof)
    return step


def sample_workspace(chain: LegChain, n: int, rng: np.random.Generator) -> tuple[Array, Array]:
    """Sample the reachable workspace: uniform angles within the IK ranges.

    Returns:
        (n, dof) angles, rad, and (n, 3) tip positions in the base frame, mm.
    """
    q = rng.uniform(chain.lower_rad, chain.upper_rad, size=(n, chain.dof))
    return q, np.array([fk(chain, qi) for qi in q]).reshape(n, 3)
