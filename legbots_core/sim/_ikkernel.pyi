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
