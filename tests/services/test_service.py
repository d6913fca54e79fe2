"""The optimization service on a real local Ray: end to end, workers, faults, resume, metrics."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from legbots_core.experiment.binding import strategy_settings
from legbots_core.experiment.campaign import parse_runs
from legbots_core.experiment.model import run_id, simulation_dict
from legbots_core.scores import Status, penalty
from services import actors
from services.campaign.checks import check_run
from services.coordinator import Coordinator, Problem
from services.evaluation import WorkerContext
from services.runs import summarize
from store import ledger as ledgers
from store.artifacts import Store, open_store
from store.roots import open_root
from tests.services.conftest import Burst
from tests.store.conftest import BUCKET, s3_options
from tests.support import TINY, kill_after_evaluations


def setup(text: str = TINY) -> tuple[str, Problem, Any]:
    (run,) = parse_runs(text, "tiny.toml")
    exp = run.experiment
    space, _ = check_run(run, {})
    problem = Problem(exp.robot.ref, space, exp.task.name, exp.task.duration_s,
                      simulation_dict(exp.simulation), exp.seed)
    return run_id(exp), problem, strategy_settings(exp, space)


def run_to_end(root: Path, workers: int, rid: str | None = None) -> tuple[Any, list[dict]]:
    r, problem, settings = setup()
    rid = rid or r
    pool = actors.EvaluatorPool(rid, workers, store_root=str(root / "store"))
    try:
        strategy = Coordinator(rid, problem, settings, pool, root).run()
    finally:
        pool.close()
    evals = [x for x in ledgers.read(root, rid).records if x["type"] == "evaluation"]
    return strategy.status, evals


def by_id(evals: list[dict]) -> dict[str, float]:
    return {e["candidate_id"]: e["score"] for e in evals}


@pytest.mark.slow
def test_a_tiny_experiment_runs_end_to_end_and_is_recorded(ray_cluster: Any,
                                                           tmp_path: Path) -> None:
    status, evals = run_to_end(tmp_path, 2)
    # 5 (λ=4 and the re-injected x0) + 4 + 4: a fourth generation would pass the budget of 15.
    assert status.finished and status.evaluations == len(evals) == 15
    assert all(e["status"] == "ok" for e in evals)
    assert len(by_id(evals)) == len(evals), "every candidate recorded once"
    # the worker's span of every call is in the ledger; nothing streamed, no stream_s
    assert all(e["timings_s"]["total_s"] <= e["timings_s"]["worker_s"]
               and e["timings_s"]["start_unix"] < e["timings_s"]["end_unix"]
               and "stream_s" not in e["timings_s"] for e in evals)
    # every evaluation names the robot record it ran, a valid artifact in the run's store
    store = open_store(tmp_path / "store")
    robots = {e["robot_address"] for e in evals}
    assert robots == {e.address for e in store.entries("robot")}
    assert all(store.verify(a) is None for a in robots)
    s = summarize(tmp_path, setup()[0])
    assert s.status == "finished" and s.best is not None
    assert s.best["score"] == pytest.approx(status.best_f)
    assert s.meta["robot"] == "r01" and s.meta["task"] == "walk" and s.meta["dimension"] == 4


@pytest.mark.slow
def test_a_run_on_an_s3_store_keeps_its_robots_and_its_ledger_there(
        ray_cluster: Any, s3_endpoint: str, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole run on an object store (a local moto server): workers compile through it,
    the coordinator's ledger is record objects there, and the run reads back equal to the
    same run on a local directory."""
    options = json.dumps(s3_options(s3_endpoint))
    monkeypatch.setenv("LEGBOTS_STORE_OPTIONS", options)  # what the workers get
    url = f"s3://{BUCKET}/service-{time.time_ns()}"
    root = open_root(url)
    rid, problem, settings = setup()
    pool = actors.EvaluatorPool(rid, 2, store_root=url)
    try:
        strategy = Coordinator(rid, problem, settings, pool, root).run()
    finally:
        pool.close()
    evals = [x for x in ledgers.read(root, rid).records if x["type"] == "evaluation"]
    assert strategy.status.finished and len(evals) == strategy.status.evaluations == 15
    assert ledgers.runs(root) == [rid] and not ledgers.writer_active(root, rid)
    store = Store(root)
    assert {e["robot_address"] for e in evals} == {e.address for e in store.entries("robot")}
    assert summarize(root, rid).status == "finished"
    _, local = run_to_end(tmp_path, 2)
    assert by_id(local) == by_id(evals)  # the store changes nothing about the results


@pytest.mark.slow
def test_one_and_two_workers_give_the_same_result(ray_cluster: Any, tmp_path: Path) -> None:
    one, e1 = run_to_end(tmp_path / "one", 1)
    two, e2 = run_to_end(tmp_path / "two", 2)
    assert one.best_f == two.best_f and one.best_x == two.best_x
    assert by_id(e1) == by_id(e2)


@pytest.mark.slow
def test_a_hung_evaluation_times_out_and_the_run_goes_on(
        ray_cluster: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """One candidate of the second generation hangs its worker (the test hook): with
    ``evaluation_timeout_s`` it scores ``timeout``, the worker is replaced and the run
    ends with its whole budget, the timeout in the ledger."""
    text = TINY.replace("max_evaluations = 15", "max_evaluations = 15\nevaluation_timeout_s = 8")
    (run,) = parse_runs(text, "tiny.toml")
    assert run.experiment.budget.evaluation_timeout_s == 8.0
    assert run_id(run.experiment) == setup()[0]  # a time limit is not a new run
    rid, problem, settings = setup(text)
    store = str(tmp_path / "store")
    WorkerContext(store).robot("r01", dict(problem.space.morphology_fixed))  # compiled before
    hung = "r000.default.g0001.c002"
    monkeypatch.setenv(actors.HANG_ENV, hung)
    pool = actors.EvaluatorPool(rid, 2, store_root=store, timeout_s=8.0)
    try:
        strategy = Coordinator(rid, problem, settings, pool, tmp_path).run()
    finally:
        pool.close()
    records = ledgers.read(tmp_path, rid).records
    evals = {r["candidate_id"]: r for r in records if r["type"] == "evaluation"}
    assert strategy.status.finished and strategy.status.evaluations == len(evals) == 15
    assert evals[hung]["status"] == "timeout" and evals[hung]["score"] == penalty(Status.TIMEOUT)
    assert "more than 8 s" in evals[hung]["error"]
    assert all(e["status"] not in ("timeout", "failed") for cid, e in evals.items()
               if cid != hung)  # the others ran (after the penalty the search differs)
    timeouts = [r for r in records if r["type"] == "worker" and r["event"] == "timeout"]
    assert [(r["candidate_id"], r["generation"]) for r in timeouts] == [(hung, 1)]


FAULTS = TINY.replace("duration_s = 0.3", "duration_s = 1.0").replace(
    "max_evaluations = 15", "max_evaluations = 25")
"""1 s episodes, six generations: long enough for kills to land mid-run."""

EVALUATION_FIELDS = ("candidate_id", "generation", "params", "score", "terms", "scores",
                    "status", "robot_address", "seed", "code_version", "memo_key", "error")
"""What an evaluation record says about its candidate (not when or where it ran)."""


def facts(records: list[dict]) -> tuple[dict[str, dict], list[dict]]:
    """Evaluation records by candidate id (their facts) and the generation statistics."""
    evals = {r["candidate_id"]: {k: r.get(k) for k in EVALUATION_FIELDS}
             for r in records if r["type"] == "evaluation"}
    return evals, [r["stats"] for r in records if r["type"] == "generation"]


@pytest.fixture(scope="module")
def fault_free(ray_cluster: Any, tmp_path_factory: pytest.TempPathFactory
               ) -> tuple[Any, list[dict]]:
    """The FAULTS experiment without faults: its status and ledger records."""
    root = tmp_path_factory.mktemp("fault-free")
    rid, problem, settings = setup(FAULTS)
    pool = actors.EvaluatorPool(rid + "-ref", 2, store_root=str(root / "store"))
    try:
        strategy = Coordinator(rid, problem, settings, pool, root).run()
    finally:
        pool.close()
    return strategy.status, list(ledgers.read(root, rid).records)


@pytest.mark.slow
def test_a_killed_evaluator_loses_nothing_and_tells_nothing_twice(
        fault_free: tuple[Any, list[dict]], tmp_path: Path) -> None:
    """The other worker is killed when the first result arrives: it is mid-evaluation."""
    reference, ref_records = fault_free
    rid, problem, settings = setup(FAULTS)
    pool = actors.EvaluatorPool(rid, 2, store_root=str(tmp_path / "store"))
    actors.wait_until_ready(pool)
    pids = pool.pids()
    killed: list[int] = []

    def kill_the_other(p: Any) -> None:
        if not killed and p.new_evaluations == 1:
            other = 1 - int(p.last_worker)
            os.kill(pids[other], signal.SIGKILL)
            killed.append(pids[other])

    try:
        status = Coordinator(rid, problem, settings, pool, tmp_path / "run",
                             on_progress=kill_the_other).run()
    finally:
        pool.close()
    records = list(ledgers.read(tmp_path / "run", rid).records)
    evals = [x for x in records if x["type"] == "evaluation"]
    assert killed, "a worker was killed during the run"
    assert pool.lost >= 1, "its evaluation was in flight and dispatched again"
    assert len(evals) == len(by_id(evals)) == status.status.evaluations
    assert facts(records) == facts(ref_records)
    assert status.status.best_f == reference.best_f
    died = [r for r in records if r["type"] == "worker" and r["event"] == "died"]
    assert [r["pid"] for r in died] == killed and died[0]["candidate_id"] in by_id(evals)


@pytest.mark.slow
def test_a_burst_of_kills_loses_nothing_and_is_recorded(
        fault_free: tuple[Any, list[dict]], tmp_path: Path) -> None:
    """Eight kills about 1.25 s apart, each of a worker running an evaluation, many of
    them of a process Ray has just restarted: no candidate fails, the evaluations are
    those of the fault-free run, and the ledger names every death."""
    reference, ref_records = fault_free
    rid, problem, settings = setup(FAULTS)
    pool = actors.EvaluatorPool(rid, 2, store_root=str(tmp_path / "store"))
    try:
        actors.wait_until_ready(pool)
        with Burst(rid, 2, kills=8, every_s=1.25) as burst:
            status = Coordinator(rid, problem, settings, pool, tmp_path / "run").run().status
    finally:
        pool.close()
    records = list(ledgers.read(tmp_path / "run", rid).records)
    evals = [r for r in records if r["type"] == "evaluation"]
    assert [(e["candidate_id"], e["status"], e.get("error")) for e in evals
            if e["status"] != "ok"] == []
    assert facts(records) == facts(ref_records)
    assert len(burst.killed) == 8, "the burst ended within the run"
    assert status.best_f == reference.best_f and status.best_x == reference.best_x
    worker = [r for r in records if r["type"] == "worker"]
    died = [r for r in worker if r["event"] == "died"]
    assert sorted(r["pid"] for r in died) == sorted(burst.killed), "every death, once"
    assert all(r["candidate_id"] in by_id(evals) for r in died if r["candidate_id"])
    retried = {r["candidate_id"] for r in worker if r["event"] == "retry"}
    assert {r["candidate_id"] for r in died if r["candidate_id"]} <= retried
    assert summarize(tmp_path / "run", rid).evaluations == len(evals)  # readers skip them


CHILD = """
import sys
from pathlib import Path
from services import actors
from services.coordinator import Coordinator
from tests.services.test_service import setup
actors.connect(sys.argv[1])
rid, problem, settings = setup()
pool = actors.EvaluatorPool(rid + "-child", 2, store_root=sys.argv[2] + "/store")
Coordinator(rid, problem, settings, pool, Path(sys.argv[2])).run()
"""


@pytest.mark.slow
def test_a_killed_and_resumed_coordinator_ends_like_an_uninterrupted_one(
        ray_cluster: Any, tmp_path: Path) -> None:
    rid, _, _ = setup()
    reference, ref_evals = run_to_end(tmp_path / "ref", 2)
    root = tmp_path / "run"
    kill_after_evaluations([sys.executable, "-c", CHILD, ray_cluster.address, str(root)],
                           root, rid)
    before = sum(1 for r in ledgers.read(root, rid).records if r["type"] == "evaluation")
    assert 7 <= before < 15, "killed mid-run (the whole run makes 15)"
    resumed, evals = run_to_end(root, 2, rid)
    assert resumed.best_f == reference.best_f and resumed.best_x == reference.best_x
    assert by_id(evals) == by_id(ref_evals)


@pytest.mark.slow
def test_evaluation_metrics_reach_rays_metrics_endpoint(ray_cluster: Any,
                                                        tmp_path: Path) -> None:
    run_to_end(tmp_path, 2)
    import ray

    port = next(n["MetricsExportPort"] for n in ray.nodes() if n["Alive"])
    token_file = Path.home() / ".ray" / "auth_token"
    headers = {"Authorization": f"Bearer {token_file.read_text().strip()}"} \
        if token_file.exists() else {}
    rid = setup()[0]
    counter = "ray_legbots_evaluations_total{"
    deadline, text = time.monotonic() + 60, ""
    while time.monotonic() < deadline:
        req = urllib.request.Request(f"http://127.0.0.1:{port}/metrics", headers=headers)
        try:
            text = urllib.request.urlopen(req, timeout=5).read().decode()
        except OSError:
            text = ""
        if counter in text and "ray_legbots_best_score{" in text:
            break
        time.sleep(2)
    exported = {ln.split("{")[0].split(" ")[0] for ln in text.splitlines()
                if ln.startswith("ray_legbots_")}
    # The names the README lists, exactly as Ray's Prometheus endpoint exports them.
    assert {"ray_legbots_evaluations_total", "ray_legbots_evaluation_seconds_count",
            "ray_legbots_robot_cache_hits_total", "ray_legbots_robot_cache_misses_total",
            "ray_legbots_best_score", "ray_legbots_coordinator_evaluations_total"} <= exported, \
        sorted(exported)
    lines = [ln for ln in text.splitlines() if ln.startswith(counter) and f'run="{rid}"' in ln]
    assert sum(float(ln.rsplit(" ", 1)[1]) for ln in lines) >= 15, lines


def test_the_run_summary_names_the_best(tmp_path: Path) -> None:
    """Ledger reading alone (no Ray): status, counts and the best record."""
    with ledgers.LedgerWriter(tmp_path, "r1") as log:
        log.append("run", {"robot": "r01", "task": "walk"})
        for k, score in enumerate((3.0, 1.0, 2.0)):
            log.append("evaluation", {"candidate_id": f"c{k}", "score": score, "status": "ok",
                                      "terms": {"x_mm": 10.0 * k}, "params": {}})
        s = summarize(tmp_path, "r1")
        assert s.status == "running"
    s = summarize(tmp_path, "r1")
    assert s.status == "stopped" and s.evaluations == 3
    assert s.best is not None and s.best["candidate_id"] == "c1"
    assert s.meta["robot"] == "r01" and s.meta["task"] == "walk"
