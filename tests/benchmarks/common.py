"""Benchmark helpers: repeatable timings and JSON output."""

from __future__ import annotations

import json
import platform
import statistics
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
