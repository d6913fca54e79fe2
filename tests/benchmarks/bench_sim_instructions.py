"""bench_sim's comparison counted in instructions: what an evaluation executes beyond
bare stepping of the same model, function by function, the same on every run.

Wall and CPU time on this shared machine move by ±10 % between runs of one walk
(bench_sim_corpus), as much as the margin to the targets. Instructions do not: valgrind's
callgrind counts every instruction a process executes, whatever else the machine does.
A child process builds the robot, logs the walk's torques and warms up with one walk
outside the count, then runs one evaluation (:func:`simulate`) and the bare replay of the
same torques (``bench_sim.bare_stepping``), each inside ``sys.call_tracing`` so that
callgrind counts only those two calls (``--toggle-collect``) and writes each one's counts
apart (``--dump-after``). The parent reads both dumps and prints the ratio and the
functions that make up the difference.

An instruction is not a unit of time: ``rep movsb``, which glibc's memcpy uses for large
copies, counts once per byte under valgrind, where the processor moves 32-64 bytes a
cycle. pybullet's client copies its whole fixed-size state and command structures (about
30 KB each) for every joint-state and contact request, so memcpy dominates the count of
the difference and hardly the time (both copies take about 0.5 µs a step here). The
figure that counts time stays bench_sim's; this one says, repeatably, what the work is.

Run: ``python -m tests.benchmarks --out DIR sim_instructions`` (about 12 minutes; skipped
without valgrind).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from tests.benchmarks.common import REPO, write

CASES = (("r01", "bench", False), ("r04", "bench", False), ("r01", "bench", True))
TOP = 12


def child(rid: str, label: str, backlash: bool) -> None:
    """Run under callgrind: the two counted calls, then print whether the motions agree."""
    from components import corpus
    from legbots_core.sim.episode import SimSettings, simulate, task
    from legbots_core.sim.world import PhysicsSettings
    from services.evaluation import single_blas_thread
    from tests.benchmarks.bench_sim import GAIT, bare_stepping, walk_torques

    single_blas_thread()
    spec = corpus.load(rid)
    robot = corpus.compile(spec)
    gait = GAIT if label == "bench" else dict(spec.gait)
    s = SimSettings(physics=PhysicsSettings(backlash=backlash))
    torques, _ = walk_torques(robot, gait, s)
    simulate(robot, gait, task("walk"), s)  # imports and caches, outside the count
    out: dict[str, Any] = {}

    def evaluation() -> None:
        out["res"] = simulate(robot, gait, task("walk"), s)

    def bare() -> None:
        out["bare"] = bare_stepping(robot, gait, s, torques)

    sys.call_tracing(evaluation, ())
    sys.call_tracing(bare, ())
    print(json.dumps({"same_motion": out["res"].terms.get("x_mm") == out["bare"][2]}))


def functions(dump: Path) -> dict[str, int]:
    """Instructions per function, executed in the function itself, of one callgrind dump
    written with ``--compress-strings=no --compress-pos=no``.

    A cost line adds to the current ``fn=``, except the one after a ``calls=`` line, which
    is that call's inclusive cost. The self costs must add up to the dump's ``totals:``.
    """
    total, out, fn, skip = None, {}, "?", False
    for line in dump.read_text().splitlines():
        if line.startswith("fn="):
            fn = line[3:]
        elif line.startswith("calls="):
            skip = True
        elif line.startswith("totals:"):
            total = int(line.split()[1])
        elif line[:1].isdigit() or line[:1] in "+-*":
            if skip:
                skip = False
                continue
            parts = line.split()
            if len(parts) >= 2:
                out[fn] = out.get(fn, 0) + int(parts[1])
    if total is None or sum(out.values()) != total:
        raise ValueError(f"{dump}: self costs add up to {sum(out.values())}, not {total}")
    return out


def compare(evaluation: dict[str, int], bare: dict[str, int], top: int = TOP) -> dict[str, Any]:
    """The two counts' totals and ratio, and the ``top`` functions by what the evaluation
    executes beyond the bare replay, each with its share of the difference."""
    te, tb = sum(evaluation.values()), sum(bare.values())
    extra = sorted(((evaluation.get(k, 0) - bare.get(k, 0), k)
                    for k in set(evaluation) | set(bare)), reverse=True)
    diff = te - tb
    copies = sum(v for k, v in evaluation.items() if _COPY.match(k)), sum(
        v for k, v in bare.items() if _COPY.match(k))

    def rows(items: list[tuple[int, str]]) -> list[dict[str, Any]]:
        return [{"function": k, "extra": d, "share": d / diff if diff else float("nan")}
                for d, k in items]

    return {"evaluation": te, "bare": tb, "ratio": te / tb, "difference": diff,
            "memcpy": {"evaluation": copies[0], "bare": copies[1]},
            "ratio_without_memcpy": (te - copies[0]) / (tb - copies[1]),
            "top": rows([e for e in extra[:top] if e[0] > 0]),
            "fewer": rows([e for e in extra[::-1][:top // 2] if e[0] < 0])}


_COPY = re.compile(r"__(memcpy|memmove)\w*")
"""glibc's copy functions (the ifunc variants: ``__memcpy_avx_unaligned_erms``...)."""


def run_case(rid: str, label: str, backlash: bool, tmp: Path) -> dict[str, Any]:
    prefix = tmp / f"cg-{rid}-{label}-{int(backlash)}"
    cmd = ["valgrind", "--tool=callgrind", "--collect-atstart=no",
           "--toggle-collect=sys_call_tracing", "--dump-after=sys_call_tracing",
           "--compress-strings=no", "--compress-pos=no",
           f"--callgrind-out-file={prefix}.%p", sys.executable, "-m",
           "tests.benchmarks.bench_sim_instructions", "child", rid, label,
           "on" if backlash else "off"]
    env = {**os.environ, "PYTHONHASHSEED": "0"}  # str hashing's work the same every run
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, check=True)
    same = json.loads(proc.stdout.strip().splitlines()[-1])["same_motion"]
    dumps = sorted(tmp.glob(f"{prefix.name}.*.[12]"), key=lambda p: p.name)
    if len(dumps) != 2:
        raise RuntimeError(f"callgrind wrote {len(dumps)} dumps, not 2: {proc.stderr[-2000:]}")
    fig = compare(functions(dumps[0]), functions(dumps[1]))
    return {"robot": rid, "gait": label, "backlash": backlash, "same_motion": same, **fig}


def main(out_dir: Path) -> dict[str, Any]:
    if shutil.which("valgrind") is None:
        print("valgrind is not installed: skipped")
        return {}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rid, label, backlash in CASES:
            r = run_case(rid, label, backlash, Path(tmp))
            rows.append(r)
            print(f"{rid} {label} backlash {'on' if backlash else 'off'}: evaluation "
                  f"{r['evaluation'] / 1e6:.1f} M instructions, bare {r['bare'] / 1e6:.1f} M, "
                  f"ratio {r['ratio']:.4f} ({r['ratio_without_memcpy']:.4f} without memcpy, "
                  f"{r['memcpy']['evaluation'] / 1e6:.1f} M against "
                  f"{r['memcpy']['bare'] / 1e6:.1f} M), same motion {r['same_motion']}; "
                  "beyond bare (M instructions, share of the difference):")
            for t in r["top"] + r["fewer"]:
                print(f"  {t['extra'] / 1e6:9.2f} M  {100 * t['share']:6.1f} %  "
                      f"{t['function'][:110]}")
    figures = {"rows": rows}
    write(out_dir, "sim_instructions", figures)
    return figures


if __name__ == "__main__":
    if sys.argv[1:2] == ["child"]:
        child(sys.argv[2], sys.argv[3], sys.argv[4] == "on")
    else:
        main(Path("bench-results"))
