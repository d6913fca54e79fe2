"""Benchmarks (``make bench``). ``services`` is imported first, before numpy loads, for the
one BLAS thread every legbots process uses (services/__init__.py): compiled mass properties
differ in the last bit between 1 and 2 threads, and a chaotic walk then diverges (r20's
default walk: 135 mm with one thread, 46 mm with two)."""

import services  # noqa: F401
