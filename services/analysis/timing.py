"""Where a run's evaluation time went, from its ledger alone: pure functions.

Every evaluation record carries the evaluator's timings (``timings_s``, written by
:class:`services.actors.Evaluator`): ``worker_s`` is the actor's whole call, ``total_s``
the request inside it, and ``compile_s``, ``setup_s`` and ``sim_s`` (of which
``stream_s`` is the live frames' callback) its parts. :func:`worker_split` shares the
workers' time in calls out among them; :func:`by_status` tabulates it by status, with a
crawler (an ok walk with a contact impulse of at least 1 N·s, the corpus criterion's
limit) apart from a clean ok. ``legbots status`` shows both, and the service benchmarks
split their evaluations by status with the same :func:`by_status` (docs/sim-speed.md).
Idle workers are not in a ledger: a pool shared by several runs, or a run resumed later,
has no one capacity to share out.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping
from typing import Any

from services.quantities import WALK_MAX_IMPULSE_NS

PARTS = ("simulation", "compile", "setup", "streaming", "other", "unsplit")
"""The parts of a worker's call, in :func:`worker_split`'s order: the simulation (the
frame callback apart), the robot's compile or store read, the world's setup, the live
frames' callback, the rest (the request's handling and the actor's own work), and the
whole of the calls whose parts were not recorded: an evaluation that timed out (the pool
writes only how long it ran) or raised (only its ``total_s``)."""

CRAWLING = "crawling: ok with C ≥ 1 N·s"
"""What :func:`status_of`'s ``crawling`` means, for the tables that show it."""


def status_of(rec: Mapping[str, Any]) -> str:
    """The evaluation's status, ``crawling`` for an ok one with an impulse C >= 1 N s
    (services.quantities.WALK_MAX_IMPULSE_NS: the corpus criterion's limit)."""
    status = str(rec.get("status"))
    c = (rec.get("terms") or {}).get("impulse_ns")
    if status == "ok" and isinstance(c, int | float) and c >= WALK_MAX_IMPULSE_NS:
        return "crawling"
    return status


def _t(rec: Mapping[str, Any], key: str) -> float | None:
    v = (rec.get("timings_s") or {}).get(key)
    return float(v) if isinstance(v, int | float) else None


def by_status(evals: Iterable[Mapping[str, Any]], key: str = "worker_s") -> dict[str, Any]:
    """Count, median, p90 and share of the total of the wall time ``key`` of the
    evaluations by :func:`status_of` (``total_s`` where ``key`` is missing), dearest
    status first; evaluations with neither are left out."""
    groups: dict[str, list[float]] = {}
    for e in evals:
        v = _t(e, key)
        v = _t(e, "total_s") if v is None else v
        if v is None:
            continue
        groups.setdefault(status_of(e), []).append(v)
    total = sum(sum(v) for v in groups.values())
    out = {}
    for s, ts in sorted(groups.items(), key=lambda kv: -sum(kv[1])):
        ts.sort()
        out[s] = {"count": len(ts), "median_s": statistics.median(ts),
                  "p90_s": ts[min(len(ts) - 1, int(0.9 * len(ts)))],
                  "total_s": sum(ts), "share": sum(ts) / total if total else 0.0}
    return out


def worker_split(evals: Iterable[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The workers' time in calls (``worker_s``, else ``total_s``) of the evaluations
    that carry timings, the seconds and the share of each of :data:`PARTS` in it (the
    shares sum to 1) and how
    many evaluations carry none (a request the pool recorded failed without running it);
    None when no evaluation carries timings (a ledger older than them)."""
    n, missing, worker = 0, 0, 0.0
    sums = dict.fromkeys(PARTS, 0.0)
    for e in evals:
        total = _t(e, "total_s")
        if total is None:
            missing += 1
            continue
        call = _t(e, "worker_s")
        call = total if call is None else call
        n += 1
        worker += call
        sim = _t(e, "sim_s")
        if sim is None:  # timed out or raised: its parts are unknown
            sums["unsplit"] += call
            continue
        stream = _t(e, "stream_s") or 0.0
        compile_s, setup = _t(e, "compile_s") or 0.0, _t(e, "setup_s") or 0.0
        sums["simulation"] += sim - stream
        sums["streaming"] += stream
        sums["compile"] += compile_s
        sums["setup"] += setup
        sums["other"] += call - sim - compile_s - setup
    if n == 0:
        return None
    return {"evaluations": n, "without_timings": missing, "worker_s": worker,
            "seconds": sums,
            "shares": {k: v / worker if worker else 0.0 for k, v in sums.items()}}


def worker_time(evals: Iterable[Mapping[str, Any]]) -> dict[str, Any] | None:
    """:func:`worker_split` of ``evals`` with their :func:`by_status` under ``by_status``
    (what ``legbots status`` and the report's tables show); None without timings."""
    evals = list(evals)
    split = worker_split(evals)
    return None if split is None else {**split, "by_status": by_status(evals)}
