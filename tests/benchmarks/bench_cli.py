"""Start-up of the ``legbots`` command: ``--version`` and ``--help`` (issue #14: < 0.3 s),
``legbots runs --json`` on an empty store, and an evaluator's imports.

Each is run as a fresh process, as a user runs it. Figures: best and median wall time
and the child's CPU time (user + system, which a busy machine does not inflate as it
does the wall time) per run, the bare interpreter's for scale, and the heavy
libraries each left imported (none expected for ``--version`` and ``--help``: the root
imports typer and rich only, services/cli/app.py).

The evaluator's row is ``import services.evaluation`` in a fresh interpreter: what every
Ray worker that evaluates imports before its first evaluation, so every actor start and
restart pays it (docs/sim-speed.md, End to end).

``--against REV`` times the ``runs`` and evaluator rows side by side with the git revision
``REV`` (exported to a temporary directory, its C kernels built), the two trees
alternating run by run: ``python -m tests.benchmarks.bench_cli --against main``.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.benchmarks.common import REPO, exported_tree, write

REPEAT = 15
TARGET_S = 0.3
HEAVY = ("pybullet", "ray", "zarr", "zenoh", "trimesh", "scipy", "networkx", "cma", "numpy",
         "manifold3d", "fsspec", "viser")
EVALUATOR_PROBE = """
import json, sys
import services.evaluation
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)), file=sys.stderr)
"""

PROBE = """
import json, sys
sys.argv = ["legbots", *sys.argv[1:]]
from services.cli.app import main
try:
    main()
except SystemExit:
    pass
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)), file=sys.stderr)
"""


def _env(tree: Path = REPO) -> dict[str, str]:
    """As a user's shell runs it: bytecode written and reused (a shell that sets
    PYTHONDONTWRITEBYTECODE would time the compiling of every module at every start)."""
    env = {**os.environ, "PYTHONPATH": str(tree), "COLUMNS": "100"}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _once(argv: list[str], tree: Path = REPO) -> tuple[float, float]:
    """One run of ``argv`` with ``tree`` on the path: (wall s, CPU s)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True, env=_env(tree), cwd=tree)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime


def _row(walls: list[float], cpus: list[float]) -> dict[str, Any]:
    return {"best_wall_s": min(walls), "median_wall_s": statistics.median(walls),
            "median_cpu_s": statistics.median(cpus), "n": len(walls)}


def timed(argv: list[str]) -> dict[str, Any]:
    """``REPEAT`` runs of ``argv`` after one that writes the bytecode: wall and CPU seconds
    per run."""
    _once(argv)
    runs = [_once(argv) for _ in range(REPEAT)]
    return _row([w for w, _ in runs], [c for _, c in runs])


def imported(args: list[str]) -> tuple[list[str], str]:
    """The heavy modules left imported by ``legbots ARGS``, and its standard output."""
    r = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
                       capture_output=True, text=True, env=_env(), check=True)
    return json.loads(r.stderr.strip().splitlines()[-1]), r.stdout


def _cases(store: Path) -> dict[str, list[str]]:
    """The rows timed against another revision: argv for a tree on ``PYTHONPATH``."""
    entry = [sys.executable, "-c", "from services.cli.app import main; main()"]
    return {"runs --json": [*entry, "runs", "--store", str(store), "--json"],
            "evaluator imports": [sys.executable, "-c", EVALUATOR_PROBE.format(heavy=HEAVY)]}


def against(rev: str, out: Path, repeat: int = REPEAT) -> dict[str, Any]:
    """The ``runs`` and evaluator rows, ``rev`` against this tree, alternating."""
    with tempfile.TemporaryDirectory(prefix="legbots-bench-cli-") as tmp:
        trees = {"base": exported_tree(rev, Path(tmp) / "base"), "this": REPO}
        (Path(tmp) / "store").mkdir()
        cases = _cases(Path(tmp) / "store")
        got: dict[str, dict[str, list[tuple[float, float]]]] = {
            c: {k: [] for k in trees} for c in cases}
        for tree in trees.values():  # each tree's bytecode written before anything is timed
            for argv in cases.values():
                _once(argv, tree)
        for r in range(repeat):
            for name in (("base", "this") if r % 2 == 0 else ("this", "base")):
                for case, argv in cases.items():
                    got[case][name].append(_once(argv, trees[name]))
    figures: dict[str, Any] = {"against": rev}
    for case, by in got.items():
        rows = {k: _row([w for w, _ in v], [c for _, c in v]) for k, v in by.items()}
        ratio = rows["base"]["median_cpu_s"] / rows["this"]["median_cpu_s"]
        figures[case] = {**rows, "cpu_base_over_this": ratio}
        print(f"{case}: {rev} {rows['base']['median_cpu_s']:.3f} s CPU "
              f"({rows['base']['median_wall_s']:.3f} s wall), this tree "
              f"{rows['this']['median_cpu_s']:.3f} s ({rows['this']['median_wall_s']:.3f} s)"
              f": x{ratio:.2f} CPU, median of {repeat} each")
    write(out, "cli_against", figures)
    return figures


def main(out: Path) -> None:
    script = Path(sys.executable).parent / "legbots"
    entry = [str(script)] if script.exists() else [
        sys.executable, "-c", "from services.cli.app import main; main()"]
    figures: dict[str, Any] = {"target_s": TARGET_S,
                               "interpreter": timed([sys.executable, "-c", "pass"])}
    print(f"python -c pass: best {figures['interpreter']['best_wall_s']:.3f} s wall, "
          f"{figures['interpreter']['median_cpu_s']:.3f} s CPU")
    for args in (["--version"], ["--help"]):
        name = " ".join(args)
        row = timed([*entry, *args])
        heavy, stdout = imported(args)
        row.update(heavy_imported=heavy, banner="pybullet build time" in stdout,
                   under_target=row["best_wall_s"] < TARGET_S)
        figures[name] = row
        print(f"legbots {name}: best {row['best_wall_s']:.3f} s, median "
              f"{row['median_wall_s']:.3f} s wall; {row['median_cpu_s']:.3f} s CPU; heavy "
              f"imports: {', '.join(heavy) or 'none'}; banner: {row['banner']}")
    with tempfile.TemporaryDirectory(prefix="legbots-bench-cli-") as tmp:
        for name, argv in _cases(Path(tmp)).items():
            row = timed(argv)
            if name == "evaluator imports":
                r = subprocess.run(argv, capture_output=True, text=True, env=_env(), check=True)
                row["heavy_imported"] = json.loads(r.stderr.strip().splitlines()[-1])
            figures[name] = row
            print(f"{'legbots ' if name.startswith('runs') else ''}{name}: best "
                  f"{row['best_wall_s']:.3f} s, median {row['median_wall_s']:.3f} s wall; "
                  f"{row['median_cpu_s']:.3f} s CPU"
                  + (f"; heavy imports: {', '.join(row['heavy_imported'])}"
                     if "heavy_imported" in row else ""))
    load = os.getloadavg()[0]
    figures["load_average_1min"] = load
    print(f"(1-min load average {load:.1f} on {os.cpu_count()} CPUs: wall times include "
          "waiting for a CPU)")
    write(out, "cli", figures)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--against":
        against(sys.argv[2], Path("bench-results"))
    else:
        main(Path("bench-results"))
