"""manifold3d's pool of one thread against one of a thread per CPU (docs/sim-speed.md, One
CSG thread), side by side in one run.

1. *Compile.* New r01 candidates in a warm store, each compiled in a child process whose
   pool was started with 1 or with 2 threads (``mesh.start_threads`` before anything else
   touches manifold3d), the two alternating, ``ROUNDS`` times each: CPU and wall per
   candidate.
2. *Cold.* r01 and r15 compiled from nothing (the servo models and every part) in a child
   started each way, alternating: what a single compile on an idle machine gains from
   the pool's second thread, where the booleans are large enough to share.
3. *The neighbour.* This process walks r01 (6 s, its default gait, backlash on) while a
   child compiles new candidates without pause with a pool of 1 or of 2, alternating: the
   walk's wall beside each, and alone. In a pool of evaluators, one per core, that is what
   a compiling evaluator's threads cost the simulating one.

Run: ``.venv/bin/python -m tests.benchmarks csg_threads`` (needs 2 CPUs).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.benchmarks.common import REPO, write

ROUNDS = 3
CANDIDATES = 8
WALKS = 3

CHILD = """
import json, sys, tempfile, time
from legbots_core.geometry import mesh
threads = mesh.start_threads(int(sys.argv[1]))  # before anything else starts the pool
from tests.benchmarks import _compile_probe as probe  # one BLAS thread, as in the workers
from components import REGISTRY, corpus
from legbots_core.robot import compile_cached
from store.artifacts import open_store
from store.cache import StoreCache

mode, args = sys.argv[2], sys.argv[3:]
if mode == "time":  # the probe's warm store and its new candidates, timed
    probe.time_mode(args[0], int(args[1]))
    print(json.dumps({"threads": threads}))
elif mode == "cold":  # each robot from nothing: its servo models and every part
    out = {"threads": threads}
    for rid in args:
        c, w = time.process_time(), time.perf_counter()
        corpus.compile(corpus.load(rid))
        out[rid] = {"cpu_ms": (time.process_time() - c) * 1e3,
                    "wall_ms": (time.perf_counter() - w) * 1e3}
    print(json.dumps(out))
else:  # churn: new candidates without end, after a line "ready"
    spec, start = corpus.load("r01"), int(args[0])
    with tempfile.TemporaryDirectory() as tmp:
        st = open_store(tmp)
        print("ready", flush=True)
        while True:
            for v in probe.candidates(50, start):
                compile_cached(spec, REGISTRY, StoreCache(st), v)
            start += 50
"""
COLD_ROBOTS = ("r01", "r15")


def _child(threads: int, *args: str, **kw: Any) -> subprocess.Popen[str]:
    """The child of :data:`CHILD` with a pool of ``threads``: ``time OUT N``, ``cold RID…``
    or ``churn START``."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-c", CHILD, str(threads), *args], env=env,
                            cwd=REPO, stdout=subprocess.PIPE, text=True, **kw)


def _result(proc: subprocess.Popen[str], threads: int) -> dict[str, Any]:
    out, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, proc.returncode
    res: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    assert res["threads"] == threads, res["threads"]
    return res


def compile_times(tmp: Path) -> dict[int, dict[str, list[float]]]:
    """CPU and wall ms per new candidate with a pool of 1 and of 2, alternating."""
    got: dict[int, dict[str, list[float]]] = {1: {"cpu": [], "wall": []},
                                              2: {"cpu": [], "wall": []}}
    for r in range(ROUNDS):
        for n in ((1, 2) if r % 2 == 0 else (2, 1)):
            rows_file = tmp / f"time-{n}-{r}.json"
            _result(_child(n, "time", str(rows_file), str(CANDIDATES)), n)
            rows = json.loads(rows_file.read_text())
            got[n]["cpu"] += [row["cpu_ms"] for row in rows]
            got[n]["wall"] += [row["wall_ms"] for row in rows]
    return got


def cold_times() -> dict[int, dict[str, dict[str, list[float]]]]:
    """CPU and wall ms of a cold compile of each of :data:`COLD_ROBOTS`, per pool size."""
    got: dict[int, dict[str, dict[str, list[float]]]] = {
        n: {rid: {"cpu": [], "wall": []} for rid in COLD_ROBOTS} for n in (1, 2)}
    for r in range(ROUNDS):
        for n in ((1, 2) if r % 2 == 0 else (2, 1)):
            res = _result(_child(n, "cold", *COLD_ROBOTS), n)
            for rid in COLD_ROBOTS:
                got[n][rid]["cpu"].append(res[rid]["cpu_ms"])
                got[n][rid]["wall"].append(res[rid]["wall_ms"])
    return got


def neighbour_walls() -> dict[str, list[float]]:
    """The wall of a 6 s r01 walk here, beside a child compiling with a pool of 1 or 2."""
    import services.evaluation  # noqa: F401  (one BLAS thread, one CSG thread)
    from components import corpus
    from legbots_core.sim.episode import SimSettings, simulate, task

    spec = corpus.load("r01")
    robot, gait = corpus.compile(spec), dict(spec.gait)

    def walk() -> float:
        t = time.perf_counter()
        simulate(robot, gait, task("walk"), SimSettings())
        return time.perf_counter() - t

    walk()
    got: dict[str, list[float]] = {"1": [], "2": [], "alone": []}
    for r in range(ROUNDS):
        for n in ((1, 2) if r % 2 == 0 else (2, 1)):
            proc = _child(n, "churn", str(10_000 * (2 * r + n)))
            try:
                assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
                got[str(n)] += [walk() for _ in range(WALKS)]
            finally:
                proc.kill()
                proc.wait()
        got["alone"].append(walk())
    return got


def main(out_dir: Path) -> dict[str, Any]:
    if len(os.sched_getaffinity(0)) < 2:
        print("one CPU: a pool of 2 threads would not be a pool of 2 cores; skipped")
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        comp = compile_times(Path(tmp))
    med = {n: {k: statistics.median(v) for k, v in d.items()} for n, d in comp.items()}
    for n in (1, 2):
        print(f"CSG pool of {n}: new r01 candidate {med[n]['cpu']:.0f} ms CPU, "
              f"{med[n]['wall']:.0f} ms wall (median of {len(comp[n]['cpu'])})")
    print(f"pool of 2 / pool of 1: CPU x{med[2]['cpu'] / med[1]['cpu']:.2f}, "
          f"wall x{med[2]['wall'] / med[1]['wall']:.2f}")
    cold = cold_times()
    cmed = {n: {rid: {k: statistics.median(v) for k, v in d.items()} for rid, d in per.items()}
            for n, per in cold.items()}
    for rid in COLD_ROBOTS:
        one, two = cmed[1][rid], cmed[2][rid]
        print(f"cold {rid}: pool of 1 {one['cpu']:.0f} ms CPU, {one['wall']:.0f} ms wall; "
              f"pool of 2 {two['cpu']:.0f} ms CPU, {two['wall']:.0f} ms wall "
              f"(wall x{two['wall'] / one['wall']:.2f}, median of {ROUNDS})")
    walls = neighbour_walls()
    wmed = {k: statistics.median(v) for k, v in walls.items()}
    print(f"a 6 s r01 walk beside a compile with a pool of 1: {wmed['1']:.3f} s, of 2: "
          f"{wmed['2']:.3f} s (x{wmed['2'] / wmed['1']:.3f}); alone {wmed['alone']:.3f} s")
    figures = {"rounds": ROUNDS, "candidates": CANDIDATES, "walks": WALKS,
               "compile_ms": comp, "compile_ms_median": med, "cold_ms": cold,
               "cold_ms_median": cmed, "walk_s": walls,
               "walk_s_median": wmed, "neighbour_slowdown": wmed["2"] / wmed["1"]}
    write(out_dir, "csg_threads", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
