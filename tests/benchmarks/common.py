"""Benchmark helpers: repeatable timings and JSON output."""

from __future__ import annotations

import json
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def timeit(fn: Callable[[], object], repeat: int = 7, warmup: int = 1) -> dict[str, float]:
    """Run ``fn`` ``warmup`` + ``repeat`` times; best and median wall time in ms."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t) * 1e3)
    return {"best_ms": min(samples), "median_ms": statistics.median(samples), "n": repeat}


def write(out_dir: Path, topic: str, figures: dict[str, Any]) -> Path:
    """Write ``figures`` (plus machine info) to ``out_dir/topic.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {"topic": topic, "machine": platform.platform(), "python": platform.python_version(),
               **figures}
    path = out_dir / f"{topic}.json"
    path.write_text(json.dumps(figures, indent=2))
    return path


REPO = Path(__file__).resolve().parents[2]

_BUILD_KERNELS = """
import runpy, setuptools
from setuptools.command.build_ext import build_ext
found = {}
setuptools.setup = lambda **kw: found.update(kw)  # setup.py's extensions, not its metadata
runpy.run_path("setup.py")
cmd = build_ext(setuptools.Distribution({"ext_modules": found.get("ext_modules", [])}))
cmd.inplace = 1
cmd.ensure_finalized()
cmd.run()
"""
"""Builds an exported tree's C kernels in place (``setup.py``'s extension list through
setuptools' ``build_ext``, without its package metadata, which the venv's setuptools may be
too old to read): a tree without them would not import, or would time the numpy fallbacks."""


def exported_tree(rev: str, dest: Path) -> Path:
    """The git revision ``rev`` of this repository exported to ``dest``, its C kernels built
    there as make builds them in a checkout: the other side of an ``--against`` benchmark."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    if (dest / "setup.py").exists():
        subprocess.run([sys.executable, "-c", _BUILD_KERNELS], cwd=dest, check=True,
                       capture_output=True)
    return dest
