"""Cold compile time of every corpus robot at defaults, against 6 s of PyBullet at 1 ms.

For each shipped robot: the best of three cold compiles (no cache across
calls; identical solids are shared only within one robot), then the wall time
PyBullet takes to step that robot's URDF for 6000 steps of 1 ms (loaded with
``URDF_USE_INERTIA_FROM_FILE`` 10 mm above a ground plane, default velocity
motors disabled, no control). The ratio says how many simulated 6 s episodes
one compile costs.

Run: ``.venv/bin/python -m tests.benchmarks.bench_compile``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import pybullet as p

from components import corpus
from legbots_core.robot.export import whole_mesh
from legbots_core.robot.urdf import write_urdf
from tests.benchmarks.common import timeit, write

STEPS = 6000
DT_S = 0.001


def step_time_ms(urdf: Path, lowest_z_m: float) -> tuple[float, float]:
    """(load ms, 6000-step ms) of the URDF dropped 10 mm above a plane."""
    cid = p.connect(p.DIRECT)
    try:
        p.setPhysicsEngineParameter(fixedTimeStep=DT_S, numSubSteps=0, physicsClientId=cid)
        p.setGravity(0, 0, -9.8, physicsClientId=cid)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        p.createMultiBody(0, plane, physicsClientId=cid)
        t = time.perf_counter()
        body = p.loadURDF(str(urdf), basePosition=(0, 0, 0.01 - lowest_z_m),
                          flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_SELF_COLLISION,
                          physicsClientId=cid)
        load_ms = (time.perf_counter() - t) * 1e3
        joints = list(range(p.getNumJoints(body, physicsClientId=cid)))
        p.setJointMotorControlArray(body, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints),
                                    physicsClientId=cid)
        t = time.perf_counter()
        for _ in range(STEPS):
            p.stepSimulation(physicsClientId=cid)
        return load_ms, (time.perf_counter() - t) * 1e3
    finally:
        p.disconnect(cid)


def main(out_dir: Path) -> dict[str, Any]:
    rows: dict[str, dict[str, float]] = {}
    print(f"{'robot':6} {'links':>5} {'compile ms':>11} {'load ms':>8} {'6 s sim ms':>11} "
          f"{'compile/sim':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        for rid in corpus.ids():
            spec = corpus.load(rid)
            t = timeit(lambda spec=spec: corpus.compile(spec), repeat=3, warmup=0)
            robot = corpus.compile(spec)
            urdf = write_urdf(robot, Path(tmp) / rid)
            lowest = float(whole_mesh(robot).bounds_mm[0, 2]) * 1e-3
            load_ms, sim_ms = step_time_ms(urdf, lowest)
            rows[rid] = {"links": len(robot.links), "compile_ms": t["best_ms"],
                         "load_ms": load_ms, "sim_6s_ms": sim_ms,
                         "ratio": t["best_ms"] / sim_ms}
            r = rows[rid]
            print(f"{rid:6} {r['links']:5d} {r['compile_ms']:11.1f} {load_ms:8.1f} "
                  f"{sim_ms:11.1f} {r['ratio']:11.2f}", flush=True)
    figures = {"steps": STEPS, "dt_s": DT_S, "robots": rows}
    write(out_dir, "compile", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
