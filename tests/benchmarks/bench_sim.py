"""One 6 s walk evaluation against bare PyBullet stepping of the same loaded model.

Issue [sim-speed]: r01, r04 (6 legs) and r15 (8 legs) with the bench gait, and
the hexapod r13 and the octopod r15 at their robot files' gaits, backlash off
and on. The baseline builds the same World in the same start state and calls
only ``setJointMotorControlArray`` and ``stepSimulation``, replaying the walk's
own torques: the same motion (checked: it ends where the walk ends, bit for
bit), the same contacts and solver work, and none of the servo model, state
reads, contact queries or controller. Both run in this process, side by side,
interleaved, as many times as fill about ``BUDGET_S`` of bare stepping (``REPEAT`` to
``MAX_REPEAT``, column ``runs``: the machine's speed moves for seconds at a time, and a
short walk gets more chances at a quiet spell); the ratio of the best times is the figure
(targets: ≤ 1.10 with backlash off, ≤ 1.05 with it on). The machine is shared,
so the ratio is given on wall time and on this process's CPU time.

The ``loop`` column says which 1 ms loop the evaluation ran: ``c`` (the C step loop,
legbots_core.sim.steploop; docs/sim-speed.md) or ``python`` (its fallback, forced with
``LEGBOTS_PURE_PYTHON=1``). With the C loop, each repetition also runs, side by side,
the same evaluation on the Python loop (column ``py``: its ratio to bare, the before
figure; its score and terms must be the C loop's, ==) and the C loop alone, without the
controller's ticks (column ``c only``: its ratio to bare, what the step loop itself
costs against the bare replay).

The profile of each figure, µs per 1 ms step. The Python loop with every part timed
(``read`` the joint states, ``servo`` the servo model, ``apply`` the torques, ``step``
Bullet, ``contacts`` the contact accounting, ``control`` the 50 Hz controller (gait +
IK) and the base-pose checks, amortized); and, when the C loop is there, ``c_loop`` its
whole 1 ms step (read, servo, apply, step, contacts) and ``c_bare`` the same torques
applied and stepped through the same C API and nothing else: the engine's limit, so
``c_loop − c_bare`` is all the loop adds to Bullet.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components import corpus
from legbots_core.gait import gait_from_values
from legbots_core.robot.model import CompiledRobot
from legbots_core.servo import ServoBank
from legbots_core.sim import steploop
from legbots_core.sim.episode import Controller, SimSettings, simulate, task
from legbots_core.sim.world import PhysicsSettings, World
from tests.benchmarks.common import write

GAIT = {"z": 60.0, "dx": 40.0, "freq": 1.5}
CASES = (("r01", "bench"), ("r04", "bench"), ("r15", "bench"), ("r13", "default"),
         ("r15", "default"))
TARGET = {False: 1.10, True: 1.05}
REPEAT = 5
MAX_REPEAT = 15
BUDGET_S = 4.0
STEPS = 6000
PARTS = ("read", "servo", "apply", "step", "contacts", "control")
C_PARTS = ("c_loop", "c_bare")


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


def c_profile(robot: CompiledRobot, gait: Mapping[str, float], s: SimSettings,
              torques: list[np.ndarray], steps: int = STEPS) -> tuple[float, float] | None:
    """(wall s of the C loop walking, the controller's ticks not counted; wall s of the
    walk's torques replayed through the same C API); None without the C loop."""
    clock = time.perf_counter
    ctrl = Controller(robot, gait_from_values(len(robot.legs), gait))
    q_start, q_target = _start(robot, s, ctrl)
    bank = ServoBank(s.servo, q_start)
    per, dt = s.steps_per_control, s.physics.dt_s
    with World(robot, s.physics, q_start) as w:
        fast = steploop.c_loop(w.loop_ids(), bank, dt)
        if fast is None:
            return None
        spent, c_impulse = 0.0, 0.0
        for tick in range(steps // per):
            t0 = clock()
            c_impulse, _, _ = fast.run(per, q_target, c_impulse)
            spent += clock() - t0
            q_target = ctrl.targets((tick + 1) * per * dt)
    with World(robot, s.physics, q_start) as w:
        replay = steploop.c_loop(w.loop_ids(), ServoBank(s.servo, q_start), dt)
        assert replay is not None
        rows = np.ascontiguousarray(np.array(torques[:steps // per * per]))
        t0 = clock()
        replay.replay(rows)
        bare = clock() - t0
    return spent, bare


def loop_used(robot: CompiledRobot, s: SimSettings) -> str:
    """``c`` if :func:`simulate` runs the C loop for this robot here, else ``python``."""
    with World(robot, s.physics) as w:
        fast = steploop.c_loop(w.loop_ids(), ServoBank(s.servo, np.zeros(w.n_joints)),
                               s.physics.dt_s)
    return "python" if fast is None else "c"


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


def repeats(bare_s: float, least: int = REPEAT) -> int:
    """Runs of each kind for a row whose bare replay takes ``bare_s``: enough to fill
    :data:`BUDGET_S`, at least ``least``, at most :data:`MAX_REPEAT`. The machine's speed
    moves for seconds at a time; a short walk gets more chances at a quiet spell."""
    return max(least, min(MAX_REPEAT, math.ceil(BUDGET_S / max(bare_s, 1e-3))))


@dataclass
class Pairs:
    """Interleaved timings of one evaluation and one bare replay of its torques at a time,
    wall and CPU seconds of each run (bench_sim's figure, and bench_sim_corpus's)."""

    walls: list[float] = field(default_factory=list)
    cpus: list[float] = field(default_factory=list)
    bare_walls: list[float] = field(default_factory=list)
    bare_cpus: list[float] = field(default_factory=list)

    def run(self, robot: CompiledRobot, gait: Mapping[str, float], s: SimSettings,
            torques: list[np.ndarray]) -> tuple[Any, float]:
        """One evaluation, then one bare replay: (the evaluation's result, the replay's
        final x mm)."""
        t, c = time.perf_counter(), time.process_time()
        res = simulate(robot, gait, task("walk"), s)
        self.walls.append(time.perf_counter() - t)
        self.cpus.append(time.process_time() - c)
        wall, cpu, x = bare_stepping(robot, gait, s, torques)
        self.bare_walls.append(wall)
        self.bare_cpus.append(cpu)
        return res, x

    def runs(self, robot: CompiledRobot, gait: Mapping[str, float], s: SimSettings,
             torques: list[np.ndarray], least: int = REPEAT) -> Iterator[tuple[Any, float]]:
        """:meth:`run` again and again, each pair as it gives it, until there are as many as
        :func:`repeats` gives for the first bare replay's time."""
        while not self.walls or len(self.walls) < repeats(self.bare_walls[0], least):
            yield self.run(robot, gait, s, torques)

    @property
    def ratio(self) -> float:
        """Best evaluation over best bare replay, wall time."""
        return min(self.walls) / min(self.bare_walls)

    @property
    def ratio_cpu(self) -> float:
        """The same on this process's CPU time."""
        return min(self.cpus) / min(self.bare_cpus)

    def ratios(self) -> list[float]:
        """Each run's own ratio, in order."""
        return [w / b for w, b in zip(self.walls, self.bare_walls, strict=True)]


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
            loop = loop_used(robot, s)
            pairs = Pairs()
            py_walls, c_loops, c_bares = [], [], []
            for res, bare_x in pairs.runs(robot, gait, s, torques):  # noqa: B007 (last used)
                if loop == "c":  # the Python loop and the C loop alone, side by side
                    os.environ[steploop.PURE_PYTHON_ENV] = "1"
                    try:
                        t = time.perf_counter()
                        res_py = simulate(robot, gait, task("walk"), s)
                        py_walls.append(time.perf_counter() - t)
                    finally:
                        del os.environ[steploop.PURE_PYTHON_ENV]
                    assert res_py.score == res.score and res_py.terms == res.terms
                    c_times = c_profile(robot, gait, s, torques)
                    assert c_times is not None
                    c_loops.append(c_times[0])
                    c_bares.append(c_times[1])
            ratio, ratio_cpu = pairs.ratio, pairs.ratio_cpu
            bare_best = min(pairs.bare_walls)
            nan = float("nan")
            best_c = min(c_loops) if c_loops else nan
            profile.update({"c_loop": best_c / STEPS * 1e6,
                            "c_bare": (min(c_bares) if c_bares else nan) / STEPS * 1e6})
            rows.append({"robot": rid, "gait": label, "legs": len(robot.legs),
                         "joints": len(robot.joints), "backlash": backlash, "loop": loop,
                         "repeat": len(pairs.walls),
                         "eval_s": min(pairs.walls), "bare_s": bare_best,
                         "eval_cpu_s": min(pairs.cpus), "bare_cpu_s": min(pairs.bare_cpus),
                         "ratio": ratio, "ratio_cpu": ratio_cpu,
                         "ratios": pairs.ratios(),
                         "python_loop_s": min(py_walls) if py_walls else nan,
                         "ratio_python_loop": (min(py_walls) if py_walls else nan)
                         / bare_best,
                         "ratio_c_loop_alone": best_c / bare_best,
                         "target": TARGET[backlash], "meets": ratio <= TARGET[backlash],
                         "meets_cpu": ratio_cpu <= TARGET[backlash],
                         "status": str(res.status), "x_mm": res.terms.get("x_mm", float("nan")),
                         "same_motion": res.terms.get("x_mm") == bare_x,
                         "profile_us_per_step": profile})
    print(f"{'robot':6} {'gait':8} {'legs':>4} {'joints':>6} {'backlash':>8} {'loop':>6} "
          f"{'runs':>4} {'eval s':>7} {'bare s':>7} {'ratio':>6} {'cpu':>6} {'py':>6} "
          f"{'c only':>6} {'target':>6} {'same':>5} | "
          "µs per step: " + " ".join(f"{p:>8}" for p in PARTS + C_PARTS))
    for r in rows:
        prof = r["profile_us_per_step"]
        print(f"{r['robot']:6} {r['gait']:8} {r['legs']:4d} {r['joints']:6d} {r['backlash']!s:>8} "
              f"{r['loop']:>6} {r['repeat']:4d} {r['eval_s']:7.3f} {r['bare_s']:7.3f} "
              f"{r['ratio']:6.2f} {r['ratio_cpu']:6.2f} {r['ratio_python_loop']:6.2f} "
              f"{r['ratio_c_loop_alone']:6.2f} {r['target']:6.2f} {r['same_motion']!s:>5} | "
              + " ".join(f"{prof[p]:8.1f}" for p in PARTS + C_PARTS))
    figures = {"rows": rows, "gait": GAIT, "repeat": [REPEAT, MAX_REPEAT], "budget_s": BUDGET_S,
               "median_ratio_no_backlash": float(
        np.median([r["ratio"] for r in rows if not r["backlash"]])) if rows else None}
    write(out_dir, "sim", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
