"""Cost of the controller's 50 Hz tick: the C IK kernel against numpy's ik_batch.

Issue [sim-speed]: the controller cost 18-72 µs per 1 ms physics step amortized,
mostly ``legs.ik_batch``. For r01 (4 legs), r04 and r13 (6) and r15 (8), on the
first TICKS ticks of the robot's default-gait walk (targets from
:func:`foot_targets`, warm-started tick after tick as in an episode), µs per tick of:
the IK alone (kernel, ik_batch on every group), the foot targets alone (the compiled
``Controller.feet``, numpy's :func:`foot_targets`), and the whole tick
(``Controller.targets`` now; foot_targets + ik_batch + copy as it was),
measured side by side in one run (interleaved repeats, best of REPEAT), and the
whole tick's share of a physics step (÷ steps per control tick).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from components import corpus
from legbots_core.gait import foot_targets, gait_from_values
from legbots_core.sim.episode import Controller, SimSettings
from legbots_core.sim.legs import ik_batch
from tests.benchmarks.common import timeit, write

ROBOTS = ("r01", "r04", "r13", "r15")
TICKS = 300  # 6 s at 50 Hz
REPEAT = 7


def row(rid: str) -> dict[str, Any]:
    spec = corpus.load(rid)
    robot = corpus.compile(spec)
    gait = gait_from_values(len(robot.legs), spec.gait)
    ctrl = Controller(robot, gait)
    period_s = 1.0 / SimSettings().control_hz
    times = [k * period_s for k in range(TICKS)]
    feet = [foot_targets(gait, ctrl.rest_mm, t) for t in times]
    n_joints = len(robot.joints)

    def kernel() -> None:
        q = np.zeros(n_joints)
        for f in feet:
            ctrl.kernel.solve(q, f)

    def numpy() -> None:
        q = np.zeros(n_joints)
        for f in feet:
            for g in ctrl.groups:
                q[g.joints] = ik_batch(g, f[list(g.legs)], q[g.joints])

    def targets() -> None:
        ctrl.q[:] = 0.0
        for t in times:
            ctrl.targets(t)

    def old_tick() -> None:
        q = np.zeros(n_joints)
        for t in times:
            f = foot_targets(gait, ctrl.rest_mm, t)
            for g in ctrl.groups:
                q[g.joints] = ik_batch(g, f[list(g.legs)], q[g.joints])
            q.copy()

    def gait_only() -> None:
        for t in times:
            foot_targets(gait, ctrl.rest_mm, t)

    out = np.empty((len(robot.legs), 3))

    def feet_kernel() -> None:
        for t in times:
            ctrl.feet.at(out, t, gait.dx_mm, 0.0, 0.0)

    fns = {"kernel": kernel, "ik_batch": numpy, "feet_kernel": feet_kernel,
           "foot_targets": gait_only, "tick_now": targets, "tick_before": old_tick}
    best = {k: float("inf") for k in fns}
    for _ in range(REPEAT):  # interleaved: load on the machine hits every variant alike
        for k, fn in fns.items():
            best[k] = min(best[k], timeit(fn, repeat=1, warmup=0)["best_ms"])
    us = {f"{k}_us": v * 1e3 / TICKS for k, v in best.items()}
    steps = SimSettings().steps_per_control
    return {"robot": rid, "legs": len(robot.legs), "joints": n_joints, **us,
            "ik_speedup": us["ik_batch_us"] / us["kernel_us"],
            "tick_speedup": us["tick_before_us"] / us["tick_now_us"],
            "tick_now_us_per_step": us["tick_now_us"] / steps,
            "tick_before_us_per_step": us["tick_before_us"] / steps}


def main(out_dir: Path) -> dict[str, Any]:
    rows = [row(rid) for rid in ROBOTS]
    print(f"{'robot':6} {'legs':>4} {'kernel':>8} {'ik_batch':>9} {'×':>6} {'feet C':>7} "
          f"{'numpy':>7} {'tick now':>9} {'before':>8} {'×':>6} {'µs/step now':>12} "
          f"{'before':>7}")
    for r in rows:
        print(f"{r['robot']:6} {r['legs']:4d} {r['kernel_us']:8.1f} {r['ik_batch_us']:9.1f} "
              f"{r['ik_speedup']:6.1f} {r['feet_kernel_us']:7.1f} {r['foot_targets_us']:7.1f} "
              f"{r['tick_now_us']:9.1f} "
              f"{r['tick_before_us']:8.1f} {r['tick_speedup']:6.1f} "
              f"{r['tick_now_us_per_step']:12.2f} {r['tick_before_us_per_step']:7.2f}")
    figures = {"rows": rows, "ticks": TICKS, "repeat": REPEAT, "unit": "µs per 50 Hz tick"}
    write(out_dir, "ik", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
