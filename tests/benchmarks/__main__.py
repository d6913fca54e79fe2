"""Run every benchmark: ``python -m tests.benchmarks [--out DIR] [NAME ...]``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
from pathlib import Path

import tests.benchmarks as pkg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("bench-results"))
    ap.add_argument("names", nargs="*", help="bench_<name> modules to run (default: all)")
    args = ap.parse_args()
    names = sorted(m.name for m in pkgutil.iter_modules(pkg.__path__)
                   if m.name.startswith("bench_"))
    for name in names:
        if args.names and name.removeprefix("bench_") not in args.names and name not in args.names:
            continue
        print(f"== {name}", flush=True)
        importlib.import_module(f"tests.benchmarks.{name}").main(args.out)


if __name__ == "__main__":
    main()
