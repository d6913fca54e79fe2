"""The service benchmark's accounting (tests/benchmarks/timeline.py) against hand-made
ledgers whose split is known."""

from __future__ import annotations

from typing import Any

import pytest

from tests.benchmarks import timeline


def ev(gen: int, worker: int, start: float, end: float, sim: float, status: str = "ok",
       impulse: float = 0.0, stream: float = 0.0) -> dict[str, Any]:
    """An evaluation record of worker ``worker`` from ``start`` to ``end`` (unix s): 0.1 s
    compile, 0.05 s setup, ``sim`` s simulation, 0.02 s of request handling."""
    total = 0.1 + 0.05 + sim + 0.02
    return {"generation": gen, "worker": worker, "status": status,
            "terms": {"impulse_ns": impulse},
            "timings_s": {"compile_s": 0.1, "setup_s": 0.05, "sim_s": sim, "stream_s": stream,
                          "total_s": total, "worker_s": end - start, "worker_cpu_s": sim,
                          "start_unix": start, "end_unix": end}}


def test_the_capacity_splits_into_known_parts_that_sum_to_one() -> None:
    # two workers, two generations; worker 1 ends generation 0 at 3, the last ends at 4;
    # generation 1 starts at 5 on both
    evals = [ev(0, 0, 1.0, 2.5, 1.2), ev(0, 1, 1.0, 3.0, 1.7, stream=0.1),
             ev(0, 0, 2.5, 4.0, 1.2), ev(1, 0, 5.0, 6.0, 0.7), ev(1, 1, 5.0, 6.0, 0.7)]
    tl = timeline.timeline(evals, 0.0, 7.0, 2)
    s = tl["seconds"]
    assert tl["startup_s"] == 1.0 and tl["steady_s"] == 5.0 and tl["teardown_s"] == 1.0
    assert s["startup"] == 2.0 and s["teardown"] == 2.0
    assert s["barrier"] == pytest.approx(1.0)  # worker 1 waits from 3 to 4
    assert s["between_generations"] == pytest.approx(2.0)  # both wait from 4 to 5
    assert s["streaming"] == pytest.approx(0.1) and s["compile"] == pytest.approx(0.5)
    assert s["simulation"] == pytest.approx(1.2 + 1.6 + 1.2 + 0.7 + 0.7)
    assert s["request"] == pytest.approx(5 * 0.02)  # evaluate_request's own handling
    assert s["actor"] == pytest.approx(5 * 0.13)  # each call 0.13 s longer than its request
    assert s["dispatch_gaps"] == pytest.approx(0.0)  # back to back within a generation
    assert sum(tl["fractions"].values()) == pytest.approx(1.0)
    assert sum(tl["steady"].values()) == pytest.approx(1.0)
    assert [g["barrier_idle_s"] for g in tl["generations"]] == pytest.approx([1.0, 0.0])


def test_the_barrier_floor_replays_one_generation_in_ask_order_and_longest_first() -> None:
    # durations 1, 1, 4 in ask order on 2 workers: 1 | 1 then 4 -> makespan 5, 10 - 6 = 4
    # idle; longest first: 4 | 1 + 1 -> makespan 4, 8 - 6 = 2
    evals = [{**ev(0, 0, 0.0, d, d - 0.17), "candidate_id": f"c{k}"}
             for k, d in enumerate((1.0, 1.0, 4.0))]
    got = timeline.barrier_floor(evals, 2)
    assert got == pytest.approx({"ask_order": 4.0, "longest_first": 2.0})
    assert timeline.list_makespan([3.0, 1.0, 1.0, 1.0], 2) == 3.0


def test_a_process_keeps_its_role_through_a_vague_sample() -> None:
    """Ray runs the evaluators in the workers it prestarted: a process seen as an evaluator
    stays one when a later sample reads its title as an idle worker's, or not at all."""
    roles = ["other ray workers", "evaluators", "other", "other ray workers"]
    seen = None
    for r in roles:
        seen = timeline.kept_role(seen, r)
    assert seen == "evaluators"
    assert timeline.kept_role(None, "other") == "other"
    assert timeline.kept_role("other ray workers", "raylet") == "raylet"
    assert timeline.role_of("ray::Evaluator.evaluate") == "evaluators"
    assert timeline.role_of("ray::IDLE") == "other ray workers"
