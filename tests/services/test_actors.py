"""The evaluator pool on a real local Ray: what a worker's death costs a candidate."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from legbots_core.scores import Status, penalty
from services import actors
from services.evaluation import EvalRequest
from store import maintenance
from store.artifacts import open_store
from tests.services.conftest import Burst, busy_evaluators


def request(cid: str, duration_s: float) -> EvalRequest:
    return EvalRequest(cid, "r01", {}, {}, "walk", duration_s, {"backlash": False})


@pytest.mark.slow
def test_a_candidate_whose_worker_dies_every_time_is_recorded_failed(ray_cluster: Any,
                                                                    tmp_path: Path) -> None:
    """The guard against a candidate that kills its worker: every process that runs it is
    killed, and after ``max_attempts`` deaths it is recorded failed instead of retried."""
    pool = actors.EvaluatorPool("deadly", 1, max_attempts=3, store_root=str(tmp_path))
    events: list[dict[str, Any]] = []
    try:
        actors.wait_until_ready(pool)
        with Burst("deadly", 1, kills=10, every_s=0.0) as burst:
            out = pool.run([request("c0", 3.0)], on_event=events.append)
    finally:
        pool.close()
    assert out["c0"].status.value == "failed" and out["c0"].error == "worker died 3 times"
    # A kill that lands before the candidate reached the new process (its title already
    # says evaluate, its pid reply is not yet back: on a loaded machine any kill can) is a
    # death charged to no candidate; the candidate's own deaths are counted 1, 2, 3.
    died = [e for e in events if e["event"] == "died" and e["candidate_id"] is not None]
    uncharged = [e for e in events if e["event"] == "died" and e["candidate_id"] is None]
    assert [(e["candidate_id"], e["attempt"]) for e in died] == [("c0", 1), ("c0", 2), ("c0", 3)]
    assert all(e["attempt"] is None and e["pid"] in burst.killed for e in uncharged), uncharged
    # each charged death is a process the burst killed, in order
    pids = [e["pid"] for e in died]
    assert pids == [p for p in burst.killed if p in pids] and len(set(pids)) == 3
    # a retry after each death but the last; a kill that landed before the candidate reached
    # its new process sends it once more, with no death counted (the same ``deaths``)
    retries = [e for e in events if e["event"] == "retry"]
    assert [e["attempt"] for e in retries] == list(range(2, len(retries) + 2))
    assert {1, 2} <= {e["deaths"] for e in retries} <= {0, 1, 2}


@pytest.mark.slow
def test_a_call_that_reaches_a_dead_worker_costs_the_candidate_nothing(ray_cluster: Any,
                                                                      tmp_path: Path) -> None:
    """An idle worker is killed, then given work: the call fails while Ray restarts it,
    which is no death of the candidate's; it waits for the new process and runs there."""
    pool = actors.EvaluatorPool("idle-kill", 1, max_attempts=1, store_root=str(tmp_path))
    events: list[dict[str, Any]] = []
    try:
        actors.wait_until_ready(pool)
        (pid,) = pool.pids()
        assert pool.run([request("c0", 0.2)])["c0"].status.value == "ok"  # the pool knows the pid
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.1)  # dead, not yet restarted
        out = pool.run([request("c1", 0.2)], on_event=events.append)
        (new_pid,) = pool.pids()
    finally:
        pool.close()
    assert out["c1"].status.value == "ok", "max_attempts=1: a death of its own would fail it"
    kinds = [(e["event"], e.get("candidate_id")) for e in events]
    assert kinds == [("died", None), ("restarted", None), ("retry", "c1")]
    assert events[0]["pid"] == pid and events[1]["pid"] == new_pid != pid
    assert pool.deaths == 1


@pytest.mark.slow
def test_an_actor_killed_for_good_is_replaced(ray_cluster: Any, tmp_path: Path) -> None:
    """An actor that will not restart (killed without restart) is spawned again."""
    import ray

    pool = actors.EvaluatorPool("gone", 1, store_root=str(tmp_path))
    events: list[dict[str, Any]] = []
    try:
        assert pool.run([request("c0", 0.2)])["c0"].status.value == "ok"
        (pid,) = pool.pids()
        ray.kill(pool.actors[0], no_restart=True)
        out = pool.run([request("c1", 0.2)], on_event=events.append)
    finally:
        pool.close()
    assert out["c1"].status.value == "ok"
    assert [e["event"] for e in events] == ["died", "restarted", "retry"]
    assert events[0]["pid"] == pid != events[1]["pid"]


@pytest.mark.slow
def test_a_hung_evaluation_times_out_and_its_actor_is_replaced(
        ray_cluster: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A real worker sleeps in its evaluation (the test hook): after the time limit the
    pool kills it, records the candidate ``timeout`` with its penalty, starts a fresh
    process and runs the rest there."""
    monkeypatch.setenv(actors.HANG_ENV, "c1")  # the workers get it from the pool
    pool = actors.EvaluatorPool("hung", 1, store_root=str(tmp_path))
    events: list[dict[str, Any]] = []
    try:
        assert pool.run([request("c0", 0.2)])["c0"].status.value == "ok"  # compiled: store warm
        (pid,) = pool.pids()
        pool.timeout_s = 5.0
        t0 = time.monotonic()
        out = pool.run([request("c1", 0.2), request("c2", 0.2), request("c3", 0.2)],
                       on_event=events.append)
        took_s = time.monotonic() - t0
        (new_pid,) = pool.pids()
    finally:
        pool.close()
    assert out["c1"].status.value == "timeout" and out["c1"].score == penalty(Status.TIMEOUT)
    assert out["c1"].memo_key is None  # not memoized: a resumed run tries it again
    assert 5.0 < out["c1"].timings_s["total_s"] < 30.0
    assert out["c2"].status.value == out["c3"].status.value == "ok"
    assert new_pid != pid
    timeouts = [e for e in events if e["event"] == "timeout"]
    assert [(e["candidate_id"], e["pid"]) for e in timeouts] == [("c1", pid)]
    assert took_s < 60.0, "the pool waited for the hung evaluation"


def test_an_actor_starts_its_next_job_before_its_record_is_written_down(
        ray_cluster: Any, tmp_path: Path) -> None:
    """The feed's ``done`` (the ledger's fsynced line, the display, a generation's tell and
    the next ask) runs after the freed actor got its next job: while the first record is
    being taken, the actor's process is already evaluating the second."""
    pool = actors.EvaluatorPool("next-first", 1, store_root=str(tmp_path))
    seen: dict[str, bool] = {}

    def on_result(rec: Any) -> None:
        if rec.candidate_id != "c0":
            return
        deadline = time.monotonic() + 10.0
        seen["busy"] = False
        while not seen["busy"] and time.monotonic() < deadline:
            seen["busy"] = bool(busy_evaluators(["next-first-eval-0"]))
            time.sleep(0.005)

    try:
        actors.wait_until_ready(pool)
        out = pool.run([request("c0", 0.2), request("c1", 3.0)], on_result=on_result)
    finally:
        pool.close()
    assert out["c0"].status.value == out["c1"].status.value == "ok"
    assert seen == {"busy": True}


def test_the_dashboard_line_says_where_the_token_is(tmp_path: Path) -> None:
    url = "http://127.0.0.1:8265"
    assert actors.dashboard_line(url, tmp_path / "none") == f"Ray dashboard: {url}"
    token = tmp_path / "auth_token"
    token.write_text("secret\n")
    line = actors.dashboard_line(url, token)
    assert line.startswith(f"Ray dashboard: {url}  ") and str(token) in line
    assert "secret" not in line


@pytest.mark.slow
def test_the_workers_store_counters_reach_store_info(ray_cluster: Any, tmp_path: Path) -> None:
    """``legbots store info`` sums the counters processes write: the workers write theirs
    (they read 0 after any number of runs when only ``store compile`` wrote any)."""
    pool = actors.EvaluatorPool("counted", 1, store_root=str(tmp_path))
    try:
        out = pool.run([request("c0", 0.2), request("c1", 0.2)])
    finally:
        pool.close()
    assert {r.status.value for r in out.values()} == {"ok"}
    stats = maintenance.summary(open_store(tmp_path)).stats
    assert stats.misses > 0 and stats.bytes_written > 0 and stats.build_s > 0


@pytest.mark.slow
def test_a_restarted_worker_keeps_the_pools_environment(ray_cluster: Any, tmp_path: Path) -> None:
    """The pool's store reaches its actors as an argument (no runtime_env: Ray's
    prestarted workers take them), and a process Ray restarts gets it again."""
    store = tmp_path / "pool-store"
    pool = actors.EvaluatorPool("env-kept", 1, store_root=str(store))
    try:
        first = pool.run([request("c0", 0.2)])["c0"]
        assert first.pid is not None
        os.kill(first.pid, signal.SIGKILL)
        second = pool.run([replace(request("c1", 0.2), robot_values={"L1": 47.0})])["c1"]
    finally:
        pool.close()
    assert first.status.value == second.status.value == "ok" and second.pid != first.pid
    compiled = {e.address for e in open_store(store).entries("robot")}
    assert {first.robot_address, second.robot_address} <= compiled
