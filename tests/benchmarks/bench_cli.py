"""Start-up of the ``legbots`` command: ``--version`` and ``--help`` (issue #14: < 0.3 s).

Each is run as a fresh process, as a user runs it. Figures: best and median wall time
and the child's CPU time (user + system, which a busy machine does not inflate as it
does the wall time) per run, the bare interpreter's for scale, and the heavy
libraries each left imported (none expected: the root imports typer and rich only,
services/cli/app.py).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tests.benchmarks.common import write

REPEAT = 15
TARGET_S = 0.3
HEAVY = ("pybullet", "ray", "zarr", "zenoh", "trimesh", "scipy", "cma", "numpy", "manifold3d",
         "fsspec", "viser")
ROOT = Path(__file__).resolve().parents[2]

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


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "100"}


def timed(argv: list[str]) -> dict[str, Any]:
    """``REPEAT`` runs of ``argv``: wall and CPU seconds per run."""
    walls, cpus = [], []
    for _ in range(REPEAT):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True, env=_env())
        walls.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return {"best_wall_s": min(walls), "median_wall_s": statistics.median(walls),
            "median_cpu_s": statistics.median(cpus), "n": REPEAT}


def imported(args: list[str]) -> tuple[list[str], str]:
    """The heavy modules left imported by ``legbots ARGS``, and its standard output."""
    r = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
                       capture_output=True, text=True, env=_env(), check=True)
    return json.loads(r.stderr.strip().splitlines()[-1]), r.stdout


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
    load = os.getloadavg()[0]
    figures["load_average_1min"] = load
    print(f"(1-min load average {load:.1f} on {os.cpu_count()} CPUs: wall times include "
          "waiting for a CPU)")
    write(out, "cli", figures)
