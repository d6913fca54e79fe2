"""Cold compile time of every corpus robot at defaults, against 6 s of PyBullet at 1 ms.

For each shipped robot: the best of three cold compiles (no cache across
calls; identical solids are shared only within one robot), then the wall time
PyBullet takes to step that robot's URDF for 6000 steps of 1 ms (loaded with
``URDF_USE_INERTIA_FROM_FILE`` 10 mm above a ground plane, default velocity
motors disabled, no control). The ratio says how many simulated 6 s episodes
one compile costs.

Run: ``.venv/bin/python -m tests.benchmarks.bench_compile``.

``--against REV`` adds the warm-store cases, measured side by side with the
git revision ``REV`` (exported to a temporary directory) in one run, as an evaluator
compiles (one ``WorkerContext`` per child): the CPU time of compiling new r01
candidates in a warm store (where the servos and unchanged parts hit) and of r01
robots recombining their values (every part stored, only the robot new),
alternating the two trees in child processes (:mod:`tests.benchmarks._compile_probe`);
the latter with this tree's part memory off and on, alternating in one child; and a
bit-identity check of every corpus robot at its defaults and then at a shifted
parameter set (every byte of the robot record and of each part it references, plus
their addresses).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pybullet as p

from components import corpus
from legbots_core.robot.export import whole_mesh
from legbots_core.robot.urdf import write_urdf
from tests.benchmarks.common import REPO, exported_tree, timeit, write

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


_PROBE = Path(__file__).with_name("_compile_probe.py")


KINDS = {"new parts": "new candidate", "parts stored": "new robot of stored parts"}
"""The probe's row kinds -> how they print."""


def _probe(tree: Path, out: Path, *args: str) -> None:
    subprocess.run([sys.executable, str(_PROBE), args[0], str(out), *args[1:]], check=True,
                   env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin",
                        "HOME": str(out.parent)}, cwd=out.parent)


def against(rev: str, out_dir: Path, candidates: int = 8, rounds: int = 3) -> dict[str, Any]:
    """New r01 candidates in a warm store: ``rev`` against this tree, side by side."""
    with tempfile.TemporaryDirectory(prefix="legbots-bench-ab-") as tmp:
        base = exported_tree(rev, Path(tmp) / "base")
        trees = {"base": base, "this": REPO}
        cpu: dict[str, dict[str, list[float]]] = {k: {} for k in KINDS}
        wall: dict[str, dict[str, list[float]]] = {k: {} for k in KINDS}
        for r in range(rounds):  # alternate, so load on the machine hits both alike
            for name in (("base", "this") if r % 2 == 0 else ("this", "base")):
                out = Path(tmp) / f"time-{name}-{r}.json"
                _probe(trees[name], out, "time", str(candidates))
                for row in json.loads(out.read_text()):
                    cpu[row["kind"]].setdefault(name, []).append(row["cpu_ms"])
                    wall[row["kind"]].setdefault(name, []).append(row["wall_ms"])
        memory_out = Path(tmp) / "memory.json"
        _probe(REPO, memory_out, "memory", str(candidates), str(2 * rounds))
        memory: dict[str, list[float]] = {}
        for row in json.loads(memory_out.read_text()):
            memory.setdefault(row["kind"], []).append(row["cpu_ms"])
        ident = {}
        for name, tree in trees.items():
            out = Path(tmp) / f"identity-{name}.json"
            _probe(tree, out, "identity")
            ident[name] = json.loads(out.read_text())
    same_bytes = {k: (v["record"] == ident["this"][k]["record"]
                      and [p["digest"] for p in v["parts"].values()]
                      == [p["digest"] for p in ident["this"][k]["parts"].values()])
                  for k, v in ident["base"].items()}
    same_addr = {k: (v["address"] == ident["this"][k]["address"]
                     and [p["address"] for p in v["parts"].values()]
                     == [p["address"] for p in ident["this"][k]["parts"].values()])
                 for k, v in ident["base"].items()}
    med = {kind: {k: statistics.median(v) for k, v in by.items()} for kind, by in cpu.items()}
    wmed = {kind: {k: statistics.median(v) for k, v in by.items()}
            for kind, by in wall.items()}
    figures = {"against": rev, "candidates_per_round": candidates, "rounds": rounds,
               "cpu_ms_median": med, "wall_ms_median": wmed, "cpu_ms": cpu,
               "speedup_cpu": {kind: m["base"] / m["this"] for kind, m in med.items()},
               "part_memory_cpu_ms": memory,
               "part_memory_cpu_ms_median": {k: statistics.median(v) for k, v in memory.items()},
               "robots_compiled": len(same_bytes),
               "bit_identical": all(same_bytes.values()),
               "not_identical": sorted(k for k, ok in same_bytes.items() if not ok),
               "same_addresses": sorted(k for k, ok in same_addr.items() if ok)}
    for kind in KINDS:
        m, w = med[kind], wmed[kind]
        print(f"warm store, r01, {KINDS[kind]} ({len(cpu[kind]['this'])} each, CPU ms "
              f"median): {rev} {m['base']:.1f}, this tree {m['this']:.1f} "
              f"(x{m['base'] / m['this']:.2f}); wall {w['base']:.1f} vs {w['this']:.1f}")
    mm = figures["part_memory_cpu_ms_median"]
    print(f"this tree, r01, new robot of stored parts, the part memory off and on in one "
          f"process ({len(memory['on'])} each, CPU ms median): {mm['off']:.1f} vs "
          f"{mm['on']:.1f} (x{mm['off'] / mm['on']:.2f})")
    print(f"bit-identical robot records and parts: {sum(same_bytes.values())}/{len(same_bytes)}"
          f" (corpus robots at defaults and shifted); same addresses: "
          f"{sum(same_addr.values())}/{len(same_addr)}")
    write(out_dir, "compile_warm", figures)
    return figures


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--against":
        against(sys.argv[2], Path("bench-results"))
    else:
        main(Path("bench-results"))
