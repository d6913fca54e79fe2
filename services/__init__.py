"""Processes and wiring: the CLI, the coordinator, Ray actors, zenoh streaming, the viewer.

One BLAS thread everywhere: the evaluations' small linear algebra gains nothing from
threads, and a threaded reduction can change the last bits of a result, so the CLI,
the coordinator and every Ray worker (which Ray starts with one thread) must agree
for evaluations to be bit-identical wherever they run. Set before numpy is imported.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
