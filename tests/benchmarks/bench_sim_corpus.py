"""bench_sim's figure for every corpus robot: its walk at its robot file's gait, against
bare stepping of the same model, backlash off and on.

``bench_sim`` holds five cases to the targets of issue [sim-speed] (eval / bare ≤ 1.10
with backlash off, ≤ 1.05 with it on) and profiles them; this runs the same measurement
(``bench_sim.walk_torques`` and ``bench_sim.Pairs``: the same ``simulate``, the same
bare replay) on all 22 robots, so that a robot whose loop falls back to Python, or whose
motion is not the bare replay's to the bit, or whose evaluation costs more than the five
do, shows. Per row: the loop that ran, ``same`` (the walk ends where the replay ends, bit
for bit), and eval / bare as the ratio of the best of interleaved runs of each, on wall
and on CPU time, with the median of the runs' own ratios. The machine is shared and its
speed moves for seconds at a time by as much as the margin (docs/sim-speed.md, Across the
corpus), so a row gets as many runs as fill about ``bench_sim.BUDGET_S`` of bare stepping
(``REPEAT`` to ``bench_sim.MAX_REPEAT``: a short walk gets more chances at a quiet spell),
the figure to read is the corpus median of each column, and a single row over its target
is re-measured alone (``python -m tests.benchmarks.bench_sim_corpus r04 r13``) before it
is believed.

Run: ``python -m tests.benchmarks --out DIR sim_corpus`` (about 8 minutes on 2 cores).
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path
from typing import Any

from components import corpus
from legbots_core.sim.episode import SimSettings
from legbots_core.sim.world import PhysicsSettings
from tests.benchmarks.bench_sim import (
    BUDGET_S,
    MAX_REPEAT,
    STEPS,
    TARGET,
    Pairs,
    loop_used,
    walk_torques,
)
from tests.benchmarks.common import write

REPEAT = 3
"""The fewest runs of a row (bench_sim's own rows take at least 5)."""


def measure(rid: str, backlash: bool) -> dict[str, Any]:
    """One row: robot ``rid`` at its robot file's gait, evaluations and bare replays
    interleaved, as many as ``bench_sim.Pairs.runs`` takes."""
    spec = corpus.load(rid)
    robot = corpus.compile(spec)
    gait = dict(spec.gait)
    s = SimSettings(physics=PhysicsSettings(backlash=backlash))
    torques, _ = walk_torques(robot, gait, s)
    pairs = Pairs()
    *_, (res, bare_x) = pairs.runs(robot, gait, s, torques, REPEAT)
    ratio = pairs.ratio
    return {"robot": rid, "legs": len(robot.legs), "joints": len(robot.joints),
            "backlash": backlash, "repeat": len(pairs.walls), "loop": loop_used(robot, s),
            "status": str(res.status),
            "same_motion": res.terms.get("x_mm") == bare_x,
            "eval_s": min(pairs.walls), "bare_s": min(pairs.bare_walls),
            "bare_us_per_step": min(pairs.bare_walls) / STEPS * 1e6,
            "ratio": ratio, "ratio_cpu": pairs.ratio_cpu,
            "ratio_median_pair": statistics.median(pairs.ratios()),
            "target": TARGET[backlash], "meets": ratio <= TARGET[backlash]}


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per backlash setting: the corpus median, spread and count over target of each
    ratio, and whether every row ran the C loop and reproduced the bare replay."""
    out: dict[str, Any] = {}
    for backlash in (False, True):
        sel = [r for r in rows if r["backlash"] == backlash]
        if not sel:
            continue
        fig: dict[str, Any] = {"rows": len(sel), "target": TARGET[backlash],
                               "all_c_loop": all(r["loop"] == "c" for r in sel),
                               "all_same_motion": all(r["same_motion"] for r in sel),
                               "over_target": sorted(r["robot"] for r in sel if not r["meets"])}
        for key in ("ratio", "ratio_cpu", "ratio_median_pair"):
            vals = [r[key] for r in sel]
            fig[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        out["on" if backlash else "off"] = fig
    return out


def main(out_dir: Path, robots: list[str] | None = None) -> dict[str, Any]:
    rows = []
    print(f"{'robot':6} {'legs':>4} {'joints':>6} {'backlash':>8} {'loop':>6} {'bare µs':>8} "
          f"{'runs':>4} {'ratio':>6} {'cpu':>6} {'pairs':>6} {'target':>6} {'same':>5} status")
    for rid in robots or corpus.ids():
        for backlash in (False, True):
            r = measure(rid, backlash)
            rows.append(r)
            print(f"{r['robot']:6} {r['legs']:4d} {r['joints']:6d} {r['backlash']!s:>8} "
                  f"{r['loop']:>6} {r['bare_us_per_step']:8.1f} {r['repeat']:4d} {r['ratio']:6.2f} "
                  f"{r['ratio_cpu']:6.2f} {r['ratio_median_pair']:6.2f} {r['target']:6.2f} "
                  f"{r['same_motion']!s:>5} {r['status']}", flush=True)
    summ = summary(rows)
    for label, fig in summ.items():
        ratio = fig["ratio"]
        print(f"backlash {label}: {fig['rows']} robots, eval/bare median "
              f"{ratio['median']:.3f} ({ratio['min']:.2f}-{ratio['max']:.2f}), "
              f"cpu median {fig['ratio_cpu']['median']:.3f}, pairs median "
              f"{fig['ratio_median_pair']['median']:.3f}; target {fig['target']:.2f}, over: "
              f"{', '.join(fig['over_target']) or 'none'}; C loop on every row: "
              f"{fig['all_c_loop']}; the bare replay's motion on every row: "
              f"{fig['all_same_motion']}")
    figures = {"rows": rows, "summary": summ, "repeat": [REPEAT, MAX_REPEAT],
               "budget_s": BUDGET_S}
    write(out_dir, "sim_corpus", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"), sys.argv[1:] or None)
