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


def test_a_record_without_the_actors_time_counts_its_request_and_one_without_timings_none(
        ) -> None:
    got = timing.worker_split([ev(9.0, 1.0, worker_s=False), {"status": "ok"}])
    assert got is not None and got["evaluations"] == 1
    assert got["worker_s"] == pytest.approx(0.1 + 0.05 + 1.0 + 0.02)
    assert timing.worker_split([{"status": "ok", "timings_s": {}}]) is None
    assert timing.worker_split([]) is None
    assert timing.by_status([{"status": "ok"}]) == {}


@given(st.lists(st.tuples(st.floats(0.0, 100.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0),
                          st.floats(0.0, 1.0), st.floats(0.0, 1.0)), min_size=1, max_size=20))
def test_the_shares_sum_to_one_and_the_statuses_hold_every_evaluation(
        rows: list[tuple[float, float, float, float, float]]) -> None:
    evals = [ev(sim + c + s + 0.02 + extra, sim, "ok" if k % 3 else "infeasible",
                impulse=float(k % 2), stream=sim * f, compile_s=c, setup=s)
             for k, (sim, f, c, s, extra) in enumerate(rows)]
    got = timing.worker_split(evals)
    assert got is not None
    if got["worker_s"] > 0:
        assert sum(got["shares"].values()) == pytest.approx(1.0)
    assert all(v >= -1e-12 for v in got["shares"].values())
    statuses = timing.by_status(evals)
    assert sum(b["count"] for b in statuses.values()) == len(evals)
