"""The controller's damped least-squares leg IK in C (legbots_core/sim/_ikkernel.c;
docs/ik.md). Built by setup.py; see legbots_core.sim.legs.dls_kernel."""

import numpy as np
from numpy.typing import NDArray

MAX_DOF: int
"""Joints per leg the kernel supports at most."""

class Kernel:
    """Fixed legs in groups: joint origins (J, 4, 4) mm, tips (L, 3) mm, IK ranges (J,)
    rad, robot joint index per slot (J,), joints per leg (L,), target row per leg (L,),
    group offsets over the legs (G + 1,)."""

    def __init__(self, origins: NDArray[np.float64], tip: NDArray[np.float64],
                 lower: NDArray[np.float64], upper: NDArray[np.float64],
                 joints: NDArray[np.int64], dof: NDArray[np.int64], legs: NDArray[np.int64],
                 groups: NDArray[np.int64], damping_mm: float = 1.0, tol_mm: float = 1e-3,
                 max_iter: int = 10, stall: float = 0.01) -> None: ...

    def solve(self, q: NDArray[np.float64], targets: NDArray[np.float64],
              max_iter: int = ..., /) -> int:
        """Warm start from and angles into q (robot joints) in place; targets (legs, 3)
        mm; returns the iterations run, summed over the groups."""

class Feet:
    """legbots_core.gait.foot_targets of one gait and robot: knot phases (4,), 1/segment
    (3,), [step, rise] coefficients (3, 4, 2), leg phases (n,), x·rest x and y·rest y
    (n,) mm, stride frequency Hz, body height mm."""

    def __init__(self, knot_phase: NDArray[np.float64], inv_h: NDArray[np.float64],
                 coef: NDArray[np.float64], offsets: NDArray[np.float64],
                 rx: NDArray[np.float64], ry: NDArray[np.float64], freq_hz: float,
                 z_mm: float) -> None: ...

    def at(self, out: NDArray[np.float64], t_s: float, dx_mm: float, dy_mm: float,
           dtheta_rad: float, /) -> None:
        """The foot targets at t_s with the steering (dx, dy, dθ) into out (n, 3), mm."""
