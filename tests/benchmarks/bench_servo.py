"""Cost of the servo model per 1 ms step and of the controller per 50 Hz tick.

Issue [sim]: the servo model runs at every physics step, so its cost adds directly
to PyBullet's (about 50 µs per step for a 12-joint robot, docs/ecosystem.md). Figures:
µs per call of the in-place :class:`ServoBank` and of the allocating reference
:func:`servo_step` for 12, 18 and 24 joints (4, 6 and 8 legs of 3 joints), and of
:func:`foot_targets` for 4, 6 and 8 legs; the servo's share of a 50 µs step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from legbots_core.gait import Gait, foot_targets
from legbots_core.servo import ServoBank, ServoParams, servo_init, servo_step
from tests.benchmarks.common import timeit, write

CALLS = 5000
BULLET_STEP_US = 50.0  # docs/ecosystem.md, 12 joints, 1 ms step


def servo_row(n: int) -> dict[str, Any]:
    params = ServoParams()
    rng = np.random.default_rng(n)
    thetas = rng.normal(0.0, 0.5, (CALLS, n))
    target = rng.normal(0.0, 0.5, n)
    bank = ServoBank(params, thetas[0])

    def run_bank() -> None:
        for theta in thetas:
            bank.step(theta, target)

    def run_ref() -> None:
        state = servo_init(thetas[0])
        for theta in thetas:
            state, _ = servo_step(params, state, theta, target)

    loop = timeit(lambda: [None for _ in thetas])  # the bare Python loop, subtracted
    fast, ref = timeit(run_bank), timeit(run_ref)
    per = 1e3 / CALLS
    bank_us = (fast["best_ms"] - loop["best_ms"]) * per
    ref_us = (ref["best_ms"] - loop["best_ms"]) * per
    return {"joints": n, "bank_us": bank_us, "reference_us": ref_us,
            "share_of_50us_step": bank_us / BULLET_STEP_US}


def gait_row(n_legs: int) -> dict[str, Any]:
    phases = tuple(0.5 if k % 2 == 0 else 0.0 for k in range(2, n_legs + 1))
    gait = Gait(phases=phases)
    angles = np.linspace(0.0, 2 * np.pi, n_legs, endpoint=False) + 0.3
    tips = np.stack([100 * np.cos(angles), 100 * np.sin(angles), np.zeros(n_legs)], axis=1)
    calls = 1000
    t = timeit(lambda: [foot_targets(gait, tips, 0.02 * k) for k in range(calls)])
    return {"legs": n_legs, "foot_targets_us": t["best_ms"] * 1e3 / calls}


def main(out_dir: Path) -> dict[str, Any]:
    servo = [servo_row(n) for n in (12, 18, 24)]
    gait = [gait_row(n) for n in (4, 6, 8)]
    print(f"{'joints':>6} {'bank µs':>8} {'ref µs':>8} {'of 50 µs':>9}")
    for r in servo:
        print(f"{r['joints']:6d} {r['bank_us']:8.2f} {r['reference_us']:8.2f} "
              f"{100 * r['share_of_50us_step']:8.1f}%")
    print(f"{'legs':>6} {'foot_targets µs':>16}")
    for r in gait:
        print(f"{r['legs']:6d} {r['foot_targets_us']:16.1f}")
    figures = {"servo": servo, "gait": gait, "calls": CALLS}
    write(out_dir, "servo", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
