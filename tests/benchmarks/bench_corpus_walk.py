"""The baseline: every corpus robot at its default gait, and r01 with a hand-picked gait.

The default gait is the robot file's ``[gait]`` table over the controller's defaults.

Issue [sim]: a table for every corpus robot at the controller's default gait
(6 s walk, backlash on): distance, speed, energy, contact penalty, status. It is
the baseline the optimizer must beat, whatever it shows.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from components import corpus
from legbots_core.robot import CompiledRobot
from legbots_core.sim.episode import EvalResult, simulate, task
from tests.benchmarks.common import write
from tests.components.test_walking import HAND_PICKED


def cases() -> list[tuple[str, Mapping[str, float] | None]]:
    """(robot, gait) of every walk: each corpus robot at its default gait (None), and r01
    with the hand-picked one."""
    return [(rid, None) for rid in corpus.ids()] + [("r01", HAND_PICKED)]


def walk(rid: str, gait: Mapping[str, float] | None) -> tuple[CompiledRobot, EvalResult, float]:
    """(the compiled robot, its 6 s walk, the walk's wall s) of one case."""
    spec = corpus.load(rid)
    robot = corpus.compile(spec)
    t = time.perf_counter()
    res = simulate(robot, spec.gait if gait is None else gait, task("walk"))
    return robot, res, time.perf_counter() - t


def main(out_dir: Path) -> dict[str, Any]:
    rows = []
    for rid, gait in cases():
        spec = corpus.load(rid)
        robot, res, wall = walk(rid, gait)
        te = res.terms
        rows.append({"robot": rid, "gait": "hand-picked" if gait is not None else "default",
                     "legs": len(robot.legs), "status": str(res.status.value),
                     "x_mm": te.get("x_mm"), "y_mm": te.get("y_mm"),
                     "speed_mm_s": te.get("speed_mm_s"), "energy_nms": te.get("energy_nms"),
                     "impulse_ns": te.get("impulse_ns"), "score": res.score, "wall_s": wall,
                     "robot_gait": dict(spec.gait) if gait is None else {}})
    print(f"{'robot':6} {'gait':11} {'legs':>4} {'status':8} {'x mm':>8} {'y mm':>8} "
          f"{'mm/s':>7} {'energy':>7} {'C N·s':>7} {'score':>10} {'wall s':>6}")
    for r in rows:
        def f(k: str, fmt: str, r: dict[str, Any] = r) -> str:
            v = r[k]
            return format(v, fmt) if isinstance(v, float) else "—"
        print(f"{r['robot']:6} {r['gait']:11} {r['legs']:4d} {r['status']:8} {f('x_mm', '8.0f')} "
              f"{f('y_mm', '8.0f')} {f('speed_mm_s', '7.0f')} {f('energy_nms', '7.2f')} "
              f"{f('impulse_ns', '7.3f')} {r['score']:10.4g} {r['wall_s']:6.1f}")
    figures = {"rows": rows}
    write(out_dir, "corpus_walk", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
