"""One 6 s walk evaluation against bare PyBullet stepping of the same loaded model.

Issue [sim]: r01, r04 (6 legs) and r15 (8 legs), backlash off and on. The
baseline builds the same World and calls only ``stepSimulation`` the same
number of times (with the servos holding the posture, so that the model
stands as during the walk and contacts are alike). Both run in this process,
side by side; the ratio is the figure (target ≤ 1.10 with backlash off).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from components import corpus
from legbots_core.gait import gait_from_values
from legbots_core.servo import ServoBank, ServoParams
from legbots_core.sim.episode import Controller, SimSettings, simulate, task
from legbots_core.sim.world import PhysicsSettings, World
from tests.benchmarks.common import write

ROBOTS = ("r01", "r04", "r15")
GAIT = {"z": 60.0, "dx": 40.0, "freq": 1.5}


def walk_torques(robot: Any, physics: PhysicsSettings, steps: int) -> list[np.ndarray]:
    """The joint torques of the walk, step by step (the evaluation's own loop, logged)."""
    ctrl = Controller(robot, gait_from_values(len(robot.legs), GAIT))
    q_target = ctrl.targets(0.0)
    bank = ServoBank(ServoParams(), q_target)
    per = SimSettings().steps_per_control
    log = []
    with World(robot, physics, q_target) as w:
        for k in range(steps):
            tau = bank.step(w.joint_angles(), q_target).copy()
            log.append(tau)
            w.apply_torques(tau)
            w.step()
            w.contacts()
            if (k + 1) % per == 0:
                q_target = ctrl.targets((k + 1) * physics.dt_s)
    return log


def bare_stepping_s(robot: Any, physics: PhysicsSettings, torques: list[np.ndarray]) -> float:
    """Wall seconds of stepping the same model through the same motion with nothing else.

    The walk's torques are replayed (a torque lasts one step in PyBullet, so each step
    still needs its setJointMotorControlArray): same contacts, same solver work, and
    none of the servo model, state reads, contact queries or controller.
    """
    q0 = Controller(robot, gait_from_values(len(robot.legs), GAIT)).targets(0.0)
    with World(robot, physics, q0) as w:
        t = time.perf_counter()
        for tau in torques:
            w.apply_torques(tau)
            w.step()
        return time.perf_counter() - t


def main(out_dir: Path) -> dict[str, Any]:
    rows = []
    for rid in ROBOTS:
        if rid not in corpus.ids():
            print(f"{rid}: not in the corpus yet, skipped")
            continue
        robot = corpus.compile(rid)
        for backlash in (False, True):
            physics = PhysicsSettings(backlash=backlash)
            walks, bares = [], []
            torques = walk_torques(robot, physics, 6000)
            for _ in range(3):
                t = time.perf_counter()
                res = simulate(robot, GAIT, task("walk"), SimSettings(physics=physics))
                walks.append(time.perf_counter() - t)
                bares.append(bare_stepping_s(robot, physics, torques))
            rows.append({"robot": rid, "legs": len(robot.legs), "joints": len(robot.joints),
                         "backlash": backlash, "eval_s": min(walks), "bare_s": min(bares),
                         "ratio": min(walks) / min(bares), "status": str(res.status),
                         "x_mm": res.terms.get("x_mm", float("nan"))})
    print(f"{'robot':6} {'legs':>4} {'joints':>6} {'backlash':>8} {'eval s':>7} {'bare s':>7} "
          f"{'ratio':>6}")
    for r in rows:
        print(f"{r['robot']:6} {r['legs']:4d} {r['joints']:6d} {r['backlash']!s:>8} "
              f"{r['eval_s']:7.3f} {r['bare_s']:7.3f} {r['ratio']:6.2f}")
    figures = {"rows": rows, "gait": GAIT, "median_ratio_no_backlash": float(np.median(
        [r["ratio"] for r in rows if not r["backlash"]])) if rows else None}
    write(out_dir, "sim", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
