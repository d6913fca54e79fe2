"""Child of ``bench_compile --against REV``: run with ``PYTHONPATH`` at one tree.

It imports only the packages (no ``tests``), so the same file measures the
tree under test and an exported older revision. ``time OUT N``: warm a fresh
store with r01 at its defaults and at a few candidates, then compile ``N`` new
candidates (each moves 1 to 4 of BODY, L1, L2, L3 to fresh whole-mm values, so
some parts are new and the servos hit), then ``N`` robots recombining their
values (each parameter from another candidate: every part is stored, only the robot
is new), and write the CPU and wall time of each. ``identity OUT``: compile every
corpus robot at its defaults and then at a shifted parameter set in one fresh store
and write a digest of every byte of each robot record and of every part it
references (their addresses apart). Both compile as an evaluator does, through one
:class:`services.evaluation.WorkerContext` (with what it keeps between robots).
``memory OUT N ROUNDS`` (this tree only): the ``N`` recombined robots of ``time``, in
fresh stores, with the evaluators' part memory off and on alternately, ``ROUNDS`` times.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
import time
from typing import Any

from components import corpus
from services.evaluation import WorkerContext, single_blas_thread
from store.artifacts import Store


def candidates(n: int, start: int) -> list[dict[str, float]]:
    """``n`` r01 parameter sets, the k-th moving 1 + k % 4 parameters to unused values."""
    spec = corpus.load("r01")
    out = []
    for k in range(start, start + n):
        v = {p.name: float(p.default) for p in spec.params}
        for i, p in enumerate(spec.params[: 1 + k % 4]):
            span = int(p.max - p.min)
            v[p.name] = float(int(p.min) + (int(p.default) - int(p.min) + 1 + 7 * k + 3 * i) % span)
        out.append(v)
    return out


def recombined(seen: list[dict[str, float]], n: int) -> list[dict[str, float]]:
    """Up to ``n`` parameter sets none of ``seen`` is, each value taken from one of them:
    the k-th takes its i-th parameter from set ``k + i * (1 + k // len(seen))``."""
    names = list(seen[0])
    out: list[dict[str, float]] = []
    for k in range(len(seen) ** 2):
        v = {name: seen[(k + i * (1 + k // len(seen))) % len(seen)][name]
             for i, name in enumerate(names)}
        if v not in seen and v not in out:
            out.append(v)
        if len(out) == n:
            break
    return out


def _timed(ctx: WorkerContext, kind: str, todo: list[dict[str, float]]) -> list[dict[str, Any]]:
    rows = []
    for v in todo:
        c, w = time.process_time(), time.perf_counter()
        ctx.robot("r01", v)
        rows.append({"kind": kind, "cpu_ms": (time.process_time() - c) * 1e3,
                     "wall_ms": (time.perf_counter() - w) * 1e3, "values": v})
    return rows


def _rows(tmp: str, n: int, **context: Any) -> list[dict[str, Any]]:
    """In a fresh store at ``tmp``, through one ``WorkerContext(**context)``: r01 at its
    defaults and a few candidates, then the timed rows of ``n`` new candidates ("new
    parts") and of ``n`` robots recombining their values ("parts stored")."""
    ctx = WorkerContext(tmp, max_robots=1, **context)
    ctx.robot("r01", {})
    for v in candidates(4, 1000):
        ctx.robot("r01", v)
    new = candidates(n, 0)
    return _timed(ctx, "new parts", new) + _timed(ctx, "parts stored", recombined(new, n))


def time_mode(out: str, n: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        rows = _rows(tmp, n)
    with open(out, "w") as f:
        json.dump(rows, f)


def memory_mode(out: str, n: int, rounds: int) -> None:
    from services.evaluation import PART_BYTES  # this tree's: older ones have no memory

    rows = []
    for r in range(rounds):
        for part_bytes in (0, PART_BYTES) if r % 2 == 0 else (PART_BYTES, 0):
            with tempfile.TemporaryDirectory() as tmp:
                rows += [{**row, "kind": "on" if part_bytes else "off"}
                         for row in _rows(tmp, n, part_bytes=part_bytes)
                         if row["kind"] == "parts stored"]
    with open(out, "w") as f:
        json.dump(rows, f)


def _artifact_digest(st: Store, address: str) -> str:
    """Every byte of the artifact's attributes and arrays, except the part addresses a
    robot record names (they carry the compiler's source digest; compared apart)."""
    art = st.get(address)
    assert art is not None, address
    attrs = dict(art.attrs)
    if "meta" in attrs:
        attrs["meta"] = {**attrs["meta"], "meshes": sorted(attrs["meta"]["meshes"])}
    h = hashlib.sha256(json.dumps(attrs, sort_keys=True).encode())
    for name in sorted(art.arrays):
        a = art.arrays[name]
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def identity_mode(out: str) -> None:
    robots: dict[str, Any] = {}
    for rid in corpus.ids():
        spec = corpus.load(rid)
        shifted = {p.name: float(p.default + 0.37 * (p.max - p.default)) for p in spec.params}
        with tempfile.TemporaryDirectory() as tmp:
            ctx = WorkerContext(tmp, max_robots=1)
            st = ctx.cache.store
            for label, values in (("defaults", {}), ("shifted", shifted)):
                _, address, _ = ctx.robot(rid, values)
                art = st.get(address)
                assert art is not None
                meshes = art.attrs["meta"]["meshes"]
                robots[f"{rid}/{label}"] = {
                    "address": address, "record": _artifact_digest(st, address),
                    "parts": {k: {"address": a, "digest": _artifact_digest(st, a)}
                              for k, a in sorted(meshes.items())}}
    with open(out, "w") as f:
        json.dump(robots, f)


if __name__ == "__main__":
    single_blas_thread()  # as in the workers: the same sums, the same bits
    if sys.argv[1] == "time":
        time_mode(sys.argv[2], int(sys.argv[3]))
    elif sys.argv[1] == "memory":
        memory_mode(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        identity_mode(sys.argv[2])
