"""One 6 s walk evaluation against bare PyBullet stepping of the same loaded model.

Issue [sim-speed]: r01, r04 (6 legs) and r15 (8 legs) with the bench gait, and
the hexapod r13 and the octopod r15 at their robot files' gaits, backlash off
and on. The baseline builds the same World in the same start state and calls
only ``setJointMotorControlArray`` and ``stepSimulation``, replaying the walk's
own torques: the same motion (checked: it ends where the walk ends, bit for
bit), the same contacts and solver work, and none of the servo model, state
reads, contact queries or controller. Both run in this process, side by side,
``REPEAT`` times interleaved; the ratio of the best times is the figure
(targets: ≤ 1.10 with backlash off, ≤ 1.05 with it on). The machine is shared,
so the ratio is given on wall time and on this process's CPU time.

The profile of each figure: the walk's loop again with every part timed,
µs per 1 ms step (``read`` the joint states, ``servo`` the servo model,
``apply`` the torques, ``step`` Bullet, ``contacts`` the contact accounting,
``control`` the 50 Hz controller (gait + IK) and the base-pose checks, amortized).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from components import corpus
from legbots_core.gait import gait_from_values
from legbots_core.robot.model import CompiledRobot
from legbots_core.servo import ServoBank
from legbots_core.sim.episode import Controller, SimSettings, simulate, task
from legbots_core.sim.world import PhysicsSettings, World
from tests.benchmarks.common import write

GAIT = {"z": 60.0, "dx": 40.0, "freq": 1.5}
CASES = (("r01", "bench"), ("r04", "bench"), ("r15", "bench"), ("r13", "default"),
         ("r15", "default"))
TARGET = {False: 1.10, True: 1.05}
REPEAT = 5
STEPS = 6000
PARTS = ("read", "servo", "apply", "step", "contacts", "control")


def _start(robot: CompiledRobot, s: SimSettings, ctrl: Controller) -> tuple[np.ndarray, np.ndarray]:
    """(start joint angles, first targets) as :func:`simulate` sets them."""
    q_target = ctrl.targets(0.0)
    q_start = np.zeros(len(robot.joints)) if s.start == "zero-pose" else q_target
    return q_start, q_target


def walk_torques(robot: CompiledRobot, gait: Mapping[str, float], s: SimSettings,
                 steps: int = STEPS) -> tuple[list[np.ndarray], dict[str, float]]:
    """The walk's joint torques step by step (the evaluation's own loop, logged), and the
    loop's profile: µs per step of each of :data:`PARTS`."""
    clock = time.perf_counter
    ctrl = Controller(robot, gait_from_values(len(robot.legs), gait))
    q_start, q_target = _start(robot, s, ctrl)
    bank = ServoBank(s.servo, q_start)
    per = s.steps_per_control
    log, acc = [], dict.fromkeys(PARTS, 0.0)
    with World(robot, s.physics, q_start) as w:
        for k in range(steps):
            t0 = clock()
            q = w.joint_angles()
            t1 = clock()
            tau = bank.step(q, q_target)
            t2 = clock()
            log.append(tau.copy())
            t3 = clock()
            w.apply_torques(tau)
            t4 = clock()
            w.step()
            t5 = clock()
            w.contact_normals()
            t6 = clock()
            for part, dt in zip(PARTS[:5], (t1 - t0, t2 - t1, t4 - t3, t5 - t4, t6 - t5),
                                strict=True):
                acc[part] += dt
            if (k + 1) % per == 0:
                t0 = clock()
                w.base_pose()
                w.base_velocity()
                q_target = ctrl.targets((k + 1) * s.physics.dt_s)
                acc["control"] += clock() - t0
    return log, {k: v / steps * 1e6 for k, v in acc.items()}


def bare_stepping(robot: CompiledRobot, gait: Mapping[str, float], s: SimSettings,
                  torques: list[np.ndarray]) -> tuple[float, float, float]:
    """(wall s, CPU s, final x mm) of stepping the same model through the same motion.

    The walk's torques are replayed (a torque lasts one step in PyBullet, so each step
    still needs its setJointMotorControlArray).
    """
    ctrl = Controller(robot, gait_from_values(len(robot.legs), gait))
    q_start, _ = _start(robot, s, ctrl)
    with World(robot, s.physics, q_start) as w:
        x0 = w.base_pose()[0]
        t, c = time.perf_counter(), time.process_time()
        for tau in torques:
            w.apply_torques(tau)
            w.step()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        x = float((w.base_pose()[0][0] - x0[0]) * 1e3)
    return wall, cpu, x


def main(out_dir: Path) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    for rid, label in CASES:
        if rid not in corpus.ids():
            print(f"{rid}: not in the corpus yet, skipped")
            continue
        spec = corpus.load(rid)
        robot = corpus.compile(spec)
        gait = GAIT if label == "bench" else dict(spec.gait)
        for backlash in (False, True):
            s = SimSettings(physics=PhysicsSettings(backlash=backlash))
            torques, profile = walk_torques(robot, gait, s)
            walls, cpus, bare_walls, bare_cpus = [], [], [], []
            for _ in range(REPEAT):
                t, c = time.perf_counter(), time.process_time()
                res = simulate(robot, gait, task("walk"), s)
                walls.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c)
                bw, bc, bare_x = bare_stepping(robot, gait, s, torques)
                bare_walls.append(bw)
                bare_cpus.append(bc)
            ratio, ratio_cpu = min(walls) / min(bare_walls), min(cpus) / min(bare_cpus)
            rows.append({"robot": rid, "gait": label, "legs": len(robot.legs),
                         "joints": len(robot.joints), "backlash": backlash,
                         "eval_s": min(walls), "bare_s": min(bare_walls),
                         "eval_cpu_s": min(cpus), "bare_cpu_s": min(bare_cpus),
                         "ratio": ratio, "ratio_cpu": ratio_cpu,
                         "ratios": [w / b for w, b in zip(walls, bare_walls, strict=True)],
                         "target": TARGET[backlash], "meets": ratio <= TARGET[backlash],
                         "meets_cpu": ratio_cpu <= TARGET[backlash],
                         "status": str(res.status), "x_mm": res.terms.get("x_mm", float("nan")),
                         "same_motion": res.terms.get("x_mm") == bare_x,
                         "profile_us_per_step": profile})
    print(f"{'robot':6} {'gait':8} {'legs':>4} {'joints':>6} {'backlash':>8} {'eval s':>7} "
          f"{'bare s':>7} {'ratio':>6} {'cpu':>6} {'target':>6} {'same':>5} | µs per step: "
          + " ".join(f"{p:>8}" for p in PARTS))
    for r in rows:
        prof = r["profile_us_per_step"]
        print(f"{r['robot']:6} {r['gait']:8} {r['legs']:4d} {r['joints']:6d} {r['backlash']!s:>8} "
              f"{r['eval_s']:7.3f} {r['bare_s']:7.3f} {r['ratio']:6.2f} {r['ratio_cpu']:6.2f} "
              f"{r['target']:6.2f} {r['same_motion']!s:>5} | "
              + " ".join(f"{prof[p]:8.1f}" for p in PARTS))
    figures = {"rows": rows, "gait": GAIT, "repeat": REPEAT, "median_ratio_no_backlash": float(
        np.median([r["ratio"] for r in rows if not r["backlash"]])) if rows else None}
    write(out_dir, "sim", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
