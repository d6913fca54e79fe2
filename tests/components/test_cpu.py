"""Compiled robots have the same bits on every CPU, and with any number of CSG threads.

OpenBLAS picks its kernels by the CPU at run time (``OPENBLAS_CORETYPE`` forces one); a
product or an eigen-decomposition handed to it differs in the last bits between kernels
(fused multiply-adds, another summation order). The compiler keeps BLAS out of what it
stores (legbots_core.geometry.transforms.mul, massprops.eigh3), so the robot records and
parts of a store shared by a cluster's nodes do not depend on the node that compiled them.
This compiles corpus robots under several kernels, each in its own process, and compares
every byte of each record and of every part it references. Before those changes, r01's
record and 2 of its 8 parts differed between the Prescott and Haswell kernels.

manifold3d's pool of threads is started with one thread in every process that evaluates
(legbots_core.geometry.mesh.start_threads, called by services.evaluation); the same robots
compiled with a pool of two have the same bytes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROBOTS = ("r01", "r04", "r12", "r15")
PROBE = """
import json, os, sys, tempfile
from legbots_core.geometry import mesh
assert mesh.start_threads(int(sys.argv[1])) == int(sys.argv[1])
from components import REGISTRY, corpus
from legbots_core.robot import compile_cached
from store.artifacts import open_store
from store.cache import StoreCache
from tests.support import artifact_digest as digest

out = {}
with tempfile.TemporaryDirectory() as tmp:
    st = open_store(tmp)
    for rid in sys.argv[2:]:
        spec = corpus.load(rid)
        shifted = {p.name: float(round(p.default + 0.37 * (p.max - p.default)))
                   for p in spec.params}
        for label, values in (("defaults", None), ("shifted", shifted)):
            address, _ = compile_cached(spec, REGISTRY, StoreCache(st), values)
            refs = sorted(st.get(address).refs)
            out[f"{rid}/{label}"] = [digest(st, address)] + [digest(st, r) for r in refs]
out["threads"] = len(os.listdir("/proc/self/task"))  # the main one and the pool's others
print(json.dumps(out))
"""


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def kernels() -> list[str]:
    """The OpenBLAS kernels this CPU can run: the x86-64 baseline (SSE3), Haswell's
    (AVX2 with FMA) where it has them, and the one OpenBLAS picks for it ('')."""
    flags = cpu_flags()
    if "sse3" not in flags and "pni" not in flags:
        return []
    out = ["Prescott", ""]
    if {"avx2", "fma"} <= flags:
        out.insert(1, "Haswell")
    return out


def compiled(coretype: str, tmp_path: Path, csg_threads: int = 1) -> dict[str, list[str]]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "HOME": str(tmp_path)}
    env.pop("OPENBLAS_CORETYPE", None)
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    root = Path(__file__).resolve().parents[2]
    got = subprocess.run([sys.executable, "-c", PROBE, str(csg_threads), *ROBOTS], env=env,
                         cwd=root,
                         capture_output=True, text=True, timeout=600, check=True)
    result: dict[str, list[str]] = json.loads(got.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.slow
def test_compiled_robots_are_byte_identical_under_every_blas_kernel(tmp_path):
    ks = kernels()
    if len(ks) < 2:
        pytest.skip("not an x86-64 CPU whose OpenBLAS kernels can be chosen")
    first = compiled(ks[0], tmp_path)
    assert len(first) == 2 * len(ROBOTS) + 1 and first["threads"] == 1
    for k in ks[1:]:
        assert compiled(k, tmp_path) == first, f"kernel {k or 'native'} vs {ks[0]}"
    if len(os.sched_getaffinity(0)) >= 2:  # a pool of two: the same bytes
        two = compiled("", tmp_path, csg_threads=2)
        assert two.pop("threads") == 2
        assert two == {k: v for k, v in first.items() if k != "threads"}


def test_an_evaluating_process_compiles_on_one_thread(tmp_path):
    """services.evaluation starts manifold3d's pool with one thread, whatever the CPUs:
    a compile in that process leaves it with its main thread alone."""
    root = Path(__file__).resolve().parents[2]
    probe = ("import os, services.evaluation\n"
             "from components import REGISTRY, corpus\n"
             "from legbots_core.robot import compile_robot\n"
             "compile_robot(corpus.load('r01'), REGISTRY)\n"
             "print(len(os.listdir('/proc/self/task')))")
    got = subprocess.run([sys.executable, "-c", probe], cwd=root, capture_output=True,
                         text=True, timeout=300, check=True,
                         env={**os.environ, "HOME": str(tmp_path)})
    assert got.stdout.split()[-1] == "1", got.stdout + got.stderr
