"""Where a run's evaluation time went (services.analysis.timing) on hand-made records
whose split is known; ``legbots status`` on a real run is in tests/services/test_analyze.py."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.analysis import timing


def ev(call: float, sim: float, status: str = "ok", impulse: float = 0.0,
       stream: float = 0.0, compile_s: float = 0.1, setup: float = 0.05,
       worker_s: bool = True) -> dict[str, Any]:
    """An evaluation record: ``compile_s`` + ``setup`` + ``sim`` s + 0.02 s of request
    handling, in an actor call of ``call`` s (its ``worker_s``, left out when not
    ``worker_s``)."""
    t = {"compile_s": compile_s, "setup_s": setup, "sim_s": sim, "stream_s": stream,
         "total_s": compile_s + setup + sim + 0.02}
    if worker_s:
        t["worker_s"] = call
    return {"status": status, "terms": {"impulse_ns": impulse}, "timings_s": t}


def test_by_status_counts_crawlers_apart_and_shares_the_worker_time() -> None:
    evals = [ev(1.0, 0.5), ev(3.0, 2.5, impulse=2.0), ev(2.0, 1.5, impulse=1.0),
             ev(0.5, 0.0, "infeasible")]
    got = timing.by_status(evals)
    assert list(got) == ["crawling", "ok", "infeasible"]  # dearest first
    assert got["crawling"]["count"] == 2 and got["crawling"]["median_s"] == 2.5
    assert got["crawling"]["share"] == pytest.approx(5.0 / 6.5)
    assert got["infeasible"]["total_s"] == 0.5
    assert timing.status_of(ev(1.0, 0.5, impulse=0.999)) == "ok"  # below the limit
    assert timing.status_of(ev(1.0, 0.5, "unstable", impulse=5.0)) == "unstable"


def test_the_worker_time_splits_into_known_parts() -> None:
    # 4 s of calls: simulation 2.5 - 0.25 + 1.0, streaming 0.25, compile 0.3, setup 0.15,
    # the rest 4 - 3.5 - 0.3 - 0.15
    evals = [ev(2.0, 1.7, stream=0.25), ev(1.5, 0.8), ev(0.5, 0.0, "infeasible")]
    got = timing.worker_split(evals)
    assert got is not None
    assert got["evaluations"] == 3 and got["worker_s"] == pytest.approx(4.0)
    sh = got["shares"]
    assert list(sh) == list(timing.PARTS)
    assert sh["simulation"] == pytest.approx((2.5 - 0.25) / 4.0)
    assert sh["streaming"] == pytest.approx(0.25 / 4.0)
    assert sh["compile"] == pytest.approx(0.3 / 4.0)
    assert sh["setup"] == pytest.approx(0.15 / 4.0)
    assert sh["other"] == pytest.approx((4.0 - 2.5 - 0.3 - 0.15) / 4.0)
    assert got["seconds"]["compile"] == pytest.approx(0.3)
    assert got["seconds"]["simulation"] == pytest.approx(2.5 - 0.25)
    wt = timing.worker_time(iter(evals))  # one pass of any iterable serves both
    assert wt is not None and wt["shares"] == sh
    assert wt["by_status"] == timing.by_status(evals)


def test_a_record_without_the_actors_time_counts_its_request_and_one_without_timings_none(
        ) -> None:
    got = timing.worker_split([ev(9.0, 1.0, worker_s=False), {"status": "ok"}])
    assert got is not None and got["evaluations"] == 1 and got["without_timings"] == 1
    assert got["worker_s"] == pytest.approx(0.1 + 0.05 + 1.0 + 0.02)
    assert timing.worker_split([{"status": "ok", "timings_s": {}}]) is None
    assert timing.worker_split([]) is None
    assert timing.by_status([{"status": "ok"}]) == {}


def test_timeouts_and_failures_are_unsplit_and_a_record_without_streaming_has_none() -> None:
    # what the pool writes for a timeout (how long it ran), what evaluate_request keeps of
    # one that raised (its total), what the pool writes for one it never ran (nothing)
    walk = ev(2.0, 1.5)
    del walk["timings_s"]["stream_s"]  # streaming off: no callback time
    timeout = {"status": "timeout", "timings_s": {"total_s": 6.0}}
    failed = {"status": "failed", "timings_s": {"total_s": 2.0}}
    never = {"status": "failed", "timings_s": {}}
    got = timing.worker_split([walk, timeout, failed, never])
    assert got is not None
    assert got["evaluations"] == 3 and got["without_timings"] == 1
    assert got["worker_s"] == pytest.approx(10.0)
    sh = got["shares"]
    assert sh["unsplit"] == pytest.approx(8.0 / 10.0)
    assert sh["simulation"] == pytest.approx(1.5 / 10.0) and sh["streaming"] == 0.0
    assert sh["other"] == pytest.approx((2.0 - 1.5 - 0.1 - 0.05) / 10.0)
    statuses = timing.by_status([walk, timeout, failed, never])
    assert statuses["timeout"]["total_s"] == 6.0  # by its total_s: no worker_s
    assert statuses["failed"]["count"] == 1  # the one never run has no time to count
    assert timing.by_status([walk], key="sim_s")["ok"]["total_s"] == 1.5


@given(st.lists(st.tuples(st.floats(0.0, 100.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0),
                          st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.sampled_from(
                              ("ok", "crawling", "infeasible", "timeout", "none"))),
                min_size=1, max_size=20))
def test_every_evaluation_lands_in_one_status_and_unsplit_is_the_timeouts_time(
        rows: list[tuple[float, float, float, float, float, str]]) -> None:
    evals: list[dict[str, Any]] = []
    for sim, f, c, s, extra, kind in rows:
        if kind == "timeout":
            evals.append({"status": "timeout", "timings_s": {"total_s": sim + extra}})
        elif kind == "none":
            evals.append({"status": "failed", "timings_s": {}})
        else:
            evals.append(ev(sim + c + s + 0.02 + extra, sim,
                            "infeasible" if kind == "infeasible" else "ok",
                            impulse=2.0 if kind == "crawling" else 0.0, stream=sim * f,
                            compile_s=c, setup=s))
    timed = [e for e in evals if e["timings_s"]]
    got = timing.worker_split(evals)
    if not timed:
        assert got is None
        return
    assert got is not None
    assert got["evaluations"] == len(timed)
    assert got["without_timings"] == len(evals) - len(timed)
    calls = [e["timings_s"].get("worker_s", e["timings_s"]["total_s"]) for e in timed]
    assert got["worker_s"] == pytest.approx(sum(calls))
    if got["worker_s"] > 0:
        out = sum(e["timings_s"]["total_s"] for e in timed if e["status"] == "timeout")
        assert got["shares"]["unsplit"] == pytest.approx(out / got["worker_s"])
    statuses = timing.by_status(evals)
    assert sum(b["count"] for b in statuses.values()) == len(timed)
    crawlers = sum(1 for *_, kind in rows if kind == "crawling")
    assert statuses.get("crawling", {"count": 0})["count"] == crawlers
