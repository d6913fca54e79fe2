"""Processes and wiring: the CLI, the coordinator, Ray actors, zenoh streaming, the viewer.

One BLAS thread everywhere: the evaluations' small linear algebra gains nothing from
threads, and a threaded reduction can change the last bits of a result, so the CLI,
the coordinator and every Ray worker (which Ray starts with one thread) must agree
for evaluations to be bit-identical wherever they run. Set before numpy is imported.

Ray on loopback: Ray reads ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` once, when ``ray`` is
first imported; with ``0`` it takes 127.0.0.1 as the node's address and its servers
(GCS, raylet, workers, agents, metrics) listen there only. Every process that
imports ray through legbots (the CLI, a Ray Jobs entrypoint, the tests) imports this
package first, so the variable is fixed here, before anything can import ray; the
processes Ray starts inherit it. ``LEGBOTS_RAY_NODE_IP`` (an address other machines
reach) is the one way to open Ray's ports on purpose; ``services.actors.connect``
refuses to start when ray was imported before this package with another setting.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

NODE_IP_ENV = "LEGBOTS_RAY_NODE_IP"
"""The address an embedded Ray listens on and advertises (default: loopback only)."""

LOOPBACK_HOSTS = frozenset({"", "127.0.0.1", "::1", "localhost"})

RAY_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""``0``: Ray takes 127.0.0.1 as the node address (the name is Ray's; it applies on Linux)."""

_os.environ[RAY_CLUSTER_ENV] = (
    "0" if _os.environ.get(NODE_IP_ENV, "").strip() in LOOPBACK_HOSTS else "1")
_os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
