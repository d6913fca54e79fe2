"""Compiled robots have the same bits on every CPU.

OpenBLAS picks its kernels by the CPU at run time (``OPENBLAS_CORETYPE`` forces one); a
product or an eigen-decomposition handed to it differs in the last bits between kernels
(fused multiply-adds, another summation order). The compiler keeps BLAS out of what it
stores (legbots_core.geometry.transforms.mul, massprops.eigh3), so the robot records and
parts of a store shared by a cluster's nodes do not depend on the node that compiled them.
This compiles corpus robots under several kernels, each in its own process, and compares
every byte of each record and of every part it references. Before those changes, r01's
record and 2 of its 8 parts differed between the Prescott and Haswell kernels.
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
import json, sys, tempfile
from components import REGISTRY, corpus
from legbots_core.robot import compile_cached
from store.artifacts import open_store
from store.cache import StoreCache
from tests.support import artifact_digest as digest

out = {}
with tempfile.TemporaryDirectory() as tmp:
    st = open_store(tmp)
    for rid in sys.argv[1:]:
        spec = corpus.load(rid)
        shifted = {p.name: float(round(p.default + 0.37 * (p.max - p.default)))
                   for p in spec.params}
        for label, values in (("defaults", None), ("shifted", shifted)):
            address, _ = compile_cached(spec, REGISTRY, StoreCache(st), values)
            refs = sorted(st.get(address).refs)
            out[f"{rid}/{label}"] = [digest(st, address)] + [digest(st, r) for r in refs]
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


def compiled(coretype: str, tmp_path: Path) -> dict[str, list[str]]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "HOME": str(tmp_path)}
    env.pop("OPENBLAS_CORETYPE", None)
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    root = Path(__file__).resolve().parents[2]
    got = subprocess.run([sys.executable, "-c", PROBE, *ROBOTS], env=env, cwd=root,
                         capture_output=True, text=True, timeout=600, check=True)
    result: dict[str, list[str]] = json.loads(got.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.slow
def test_compiled_robots_are_byte_identical_under_every_blas_kernel(tmp_path):
    ks = kernels()
    if len(ks) < 2:
        pytest.skip("not an x86-64 CPU whose OpenBLAS kernels can be chosen")
    first = compiled(ks[0], tmp_path)
    assert len(first) == 2 * len(ROBOTS)
    for k in ks[1:]:
        assert compiled(k, tmp_path) == first, f"kernel {k or 'native'} vs {ks[0]}"
