"""The coordinator on an in-process pool (the ``Pool`` protocol, no Ray): what it asks,
decodes, records and tells, with a score that is a plain function of the request."""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import pytest

from components import corpus
from legbots_core.experiment.binding import bind, strategy_settings
from legbots_core.experiment.parse import parse_experiment
from legbots_core.robot import parse_robot
from legbots_core.scores import Status, penalty
from services.campaign.extend import continue_run
from services.campaign.scheduler import PoolShare, RunScheduler
from services.coordinator import Coordinator, Problem
from services.evaluation import EvalRecord, EvalRequest
from services.runs import summarize
from store import ledger as ledgers
from tests.legbots_core.test_experiment import RATIO_ROBOT

RATIO_EXPERIMENT = """\
[experiment]
name = "ratio"
seed = 3

[robot]
id = "toy"
search = { R = "full", L1 = "full" }

[robot.fixed]
BODY = 30
L2 = 60

[task]
name = "walk"

[gait]
search = []

[optimizer]
restarts = 0

[budget]
max_evaluations = 120
"""


class InProcessPool:
    """A Pool that scores each request with ``score(robot_values)``, in this process."""

    def __init__(self, score: Callable[[Mapping[str, float]], float]) -> None:
        self.score = score
        self.requests: list[dict[str, Any]] = []

    def run(self, requests: list[EvalRequest],
            on_result: Callable[[EvalRecord], None] | None = None,
            on_event: Callable[[dict[str, Any]], None] | None = None
            ) -> dict[str, EvalRecord]:
        out = {}
        for req in requests:
            self.requests.append(req.as_dict())
            rec = EvalRecord(req.candidate_id, self.score(req.robot_values), Status.OK,
                             memo_key=req.memo_key(), seed=req.seed)
            out[req.candidate_id] = rec
            if on_result is not None:
                on_result(rec)
        return out

    def set_best(self, score: float) -> None:
        pass


def test_a_ratio_parameter_is_searched_between_its_bounds_not_only_at_0_and_1(
        tmp_path: Path) -> None:
    spec = parse_robot(tomllib.loads(RATIO_ROBOT), "toy.toml")
    exp = parse_experiment(RATIO_EXPERIMENT)
    space = bind(exp, spec, 4)
    pool = InProcessPool(lambda v: (v["R"] - 0.37) ** 2 + ((v["L1"] - 50) / 100) ** 2)
    coord = Coordinator("ratio-run", Problem("toy.toml", space, seed=exp.seed),
                        strategy_settings(exp, space), pool, tmp_path)
    coord.run()
    tried = {r["robot_values"]["R"] for r in pool.requests}
    assert len(tried) > 10 and not tried <= {0.0, 1.0}
    assert abs(coord.progress.best_score) < 1e-3  # it found R near 0.37 (and L1 near 50)
    assert all(r["robot_values"]["L1"] == int(r["robot_values"]["L1"]) for r in pool.requests)
    assert all(r["robot_values"]["BODY"] == 30.0 for r in pool.requests)
    recorded = [r for r in ledgers.read(tmp_path, "ratio-run").records if r["type"] == "evaluation"]
    assert {r["params"]["R"] for r in recorded} == tried  # the ledger keeps the values run
    robots = {(r["params"]["R"], r["params"]["L1"]) for r in recorded}
    assert len({r["memo_key"] for r in recorded}) == len(robots)  # distinct robots, keys
    assert all(spec.resolve(r["robot_values"]) == r["robot_values"] for r in pool.requests)


R01_EXPERIMENT = RATIO_EXPERIMENT.replace('search = { R = "full", L1 = "full" }',
                                          'search = { L1 = "full", L2 = "full" }').replace(
    "[robot.fixed]\nBODY = 30\nL2 = 60", "[robot.fixed]\nBODY = 20\nL3 = 75").replace(
    'id = "toy"', 'id = "r01"')
"""Two morphology parameters of the corpus robot r01 (whose file a resumed run reads)."""


def _r01_run(root: Path, pool: InProcessPool) -> Coordinator:
    exp = parse_experiment(R01_EXPERIMENT)
    spec = corpus.load("r01")
    space = bind(exp, spec, 4)
    return Coordinator("r01-run", Problem("r01", space, seed=exp.seed),
                       strategy_settings(exp, space), pool, root)


def test_a_run_run_again_is_served_from_its_ledger_and_dispatches_nothing(
        tmp_path: Path) -> None:
    first = InProcessPool(lambda v: ((v["L1"] - 50) / 100) ** 2 + ((v["L2"] - 80) / 100) ** 2)
    done = _r01_run(tmp_path, first).run()
    again = InProcessPool(lambda v: 1e9)  # would show if anything were evaluated again
    coord = _r01_run(tmp_path, again)
    strategy = coord.run()
    assert again.requests == [] and strategy.status == done.status
    assert coord.progress.best_request["robot_values"]["L1"] == coord.progress.best_request[
        "robot_values"]["L1"] // 1  # the best's request, rebuilt from the ledger


def test_records_round_trip_through_the_ledger_and_old_ledgers_read() -> None:
    req = EvalRequest("r000.default.g0000.c001", "r01", {"L1": 60.0}, {"freq": 1.5})
    rec = EvalRecord(req.candidate_id, 12.5, Status.OK, {"x_mm": 3.0}, {"total_s": 0.2},
                     "ab" * 32, 1, "v1", req.memo_key(), 0, None, robot_cache="hit", pid=7)
    written = rec.ledger_fields(3, {"L1": 60.0, "freq": 1.5})
    assert written["scores"] == {"score": 12.5, "x_mm": 3.0} and written["status"] == "ok"
    assert EvalRecord.from_ledger(written) == EvalRecord(
        rec.candidate_id, 12.5, Status.OK, {"x_mm": 3.0}, {"total_s": 0.2}, "ab" * 32, 1, "v1",
        req.memo_key(), 0, None)  # what a worker alone knows is not written down
    old = EvalRecord.from_ledger({"candidate_id": "c", "score": None, "status": "ok"})
    assert old.told == penalty(Status.FAILED) and old.memo_key is None
    timed_out = EvalRecord.not_run(req, Status.TIMEOUT, "too long")
    assert timed_out.score == timed_out.told == penalty(Status.TIMEOUT)
    assert timed_out.memo_key is None and timed_out.seed == req.seed


def _r01(budget: int, pool: InProcessPool, root: Path, rid: str,
         on_progress: Callable[[Any], None] | None = None) -> Coordinator:
    exp = parse_experiment(R01_EXPERIMENT.replace("max_evaluations = 120",
                                                  f"max_evaluations = {budget}"))
    space = bind(exp, corpus.load("r01"), 4)
    return Coordinator(rid, Problem("r01", space, seed=exp.seed), strategy_settings(exp, space),
                       pool, root, on_progress=on_progress)


def _score(v: Mapping[str, float]) -> float:
    return ((v["L1"] - 50) / 100) ** 2 + ((v["L2"] - 80) / 100) ** 2


def _evals(root: Path, rid: str) -> list[tuple[str, float]]:
    return [(r["candidate_id"], r["score"]) for r in ledgers.verify(root, rid).records
            if r["type"] == "evaluation"]


def test_a_continued_run_keeps_the_ledger_and_goes_on_deterministically(tmp_path: Path) -> None:
    roots = [tmp_path / "a", tmp_path / "b"]
    for root in roots:
        _r01(40, InProcessPool(_score), root, "short").run()
    first = _evals(roots[0], "short")
    kept = (ledgers.run_dir(roots[0], "short") / ledgers.LEDGER).read_bytes()
    results = []
    for k, root in enumerate(roots):
        coord = _r01(100, InProcessPool(_score), root, "long")
        continue_run(root, "short", 40, "long", coord.settings, coord.problem, {})
        assert summarize(root, "long").status == "stopped"  # the copied 'finished' is old
        if k == 1:  # interrupted, its checkpoint lost: rebuilt across the budget change
            holder: list[Coordinator] = []
            holder.append(_r01(100, InProcessPool(_score), root, "long",
                               on_progress=lambda p, h=holder: p.generation >= 10 and h[0].stop()))
            assert not holder[0].run().finished
            rec = [r for r in ledgers.read(root, "long").records if r["type"] == "checkpoint"]
            (ledgers.run_dir(root, "long") / "blobs"
             / f"strategy-{rec[-1]['sha256'][:16]}.bin").unlink()
            coord = _r01(100, InProcessPool(_score), root, "long")
        strategy = coord.run()
        assert k == 0 or coord.rebuilt is not None
        results.append((_evals(root, "long"), strategy.status))
        assert summarize(root, "long").status == "finished"
    (evals, status), (evals_b, status_b) = results
    assert evals[:len(first)] == first and 40 < len(evals) <= 100  # appended, not redone
    assert len({c for c, _ in evals}) == len(evals)  # no candidate id used twice
    assert evals == evals_b and status == status_b
    assert (ledgers.run_dir(roots[0], "short") / ledgers.LEDGER).read_bytes() == kept
    again = InProcessPool(lambda v: 1e9)  # resumed: finished, nothing evaluated
    _r01(100, again, roots[0], "long").run()
    assert again.requests == []


class InProcessServePool(InProcessPool):
    """A pool of ``workers`` slots serving a feed (``EvaluatorPool.serve``) in this process:
    each step fills every free slot, then finishes one in-flight job, chosen by a fixed
    shuffle (results come back out of order, as from real workers)."""

    def __init__(self, score: Callable[[Mapping[str, float]], float], workers: int,
                 interrupt_after: int | None = None) -> None:
        super().__init__(score)
        self.workers, self.interrupt_after = workers, interrupt_after
        self.taken: list[tuple[str, int, int]] = []  # (run, jobs waiting, busy slots)
        self.saturated_steps = self.full_steps = 0

    def serve(self, feed: Any) -> None:
        import random

        rng = random.Random(7)
        flight: list[Any] = []
        answered = 0
        while not feed.finished():
            while len(flight) < self.workers and (job := feed.take()) is not None:
                flight.append(job)
                self.taken.append((job.tag, feed.pending(), len(flight)))
            if feed.pending() > 0:  # jobs wait: every slot must be busy
                self.saturated_steps += 1
                self.full_steps += len(flight) == self.workers
            job = flight.pop(rng.randrange(len(flight)))
            req = job.request
            rec = EvalRecord(req.candidate_id, self.score(req.robot_values), Status.OK,
                             memo_key=req.memo_key(), seed=req.seed)
            feed.done(job, rec)
            answered += 1
            if self.interrupt_after is not None and answered >= self.interrupt_after:
                raise KeyboardInterrupt


def _campaign(root: Path, pool: InProcessServePool, seeds: tuple[int, ...]) -> RunScheduler:
    coords = []
    for seed in seeds:
        exp = parse_experiment(R01_EXPERIMENT.replace("seed = 3", f"seed = {seed}"))
        space = bind(exp, corpus.load("r01"), 4)
        coords.append(Coordinator(f"run-{seed}", Problem("r01", space, seed=exp.seed),
                                  strategy_settings(exp, space), PoolShare(
                                      lambda score, run: None, f"run-{seed}"), root))
    return RunScheduler(coords)


def _drive(scheduler: RunScheduler, pool: InProcessServePool) -> None:
    ended = False
    try:
        scheduler.start()
        pool.serve(scheduler)
        ended = True
    finally:
        scheduler.close(ended)


def _by_id(root: Path, rid: str) -> dict[str, float]:
    return dict(_evals(root, rid))


SEEDS = (3, 4, 5)


def test_runs_of_a_campaign_give_what_each_gives_alone(tmp_path: Path) -> None:
    alone = {}
    for seed in SEEDS:
        root = tmp_path / f"alone-{seed}"
        sched = _campaign(root, InProcessServePool(_score, 1), (seed,))
        _drive(sched, InProcessServePool(_score, 1))
        alone[seed] = (_by_id(root, f"run-{seed}"), sched.coords[f"run-{seed}"].strategy.status)
    pool = InProcessServePool(_score, 5)
    sched = _campaign(tmp_path / "together", pool, SEEDS)
    _drive(sched, pool)
    for seed in SEEDS:
        got = _by_id(tmp_path / "together", f"run-{seed}")
        assert got == alone[seed][0] and len(got) > 40  # the same candidates, the same values
        assert sched.coords[f"run-{seed}"].strategy.status == alone[seed][1]
        assert summarize(tmp_path / "together", f"run-{seed}").status == "finished"
    assert "r000.default.g0000.c001" in set.intersection(  # ids alike: keyed by run too
        *(set(a[0]) for a in alone.values()))
    assert len({tuple(a[0].values()) for a in alone.values()}) == 3  # the seeds differ


def test_free_workers_go_to_the_runs_in_turn_and_none_idles_while_jobs_wait(
        tmp_path: Path) -> None:
    pool = InProcessServePool(_score, 4)
    _drive(_campaign(tmp_path, pool, SEEDS), pool)
    assert pool.saturated_steps > 20 and pool.full_steps == pool.saturated_steps
    first = [tag for tag, _, _ in pool.taken[:9]]  # every run has a generation queued
    assert [first[i:i + 3] for i in range(0, 9, 3)] == [["run-3", "run-4", "run-5"]] * 3


def test_an_interrupted_campaign_resumes_to_the_same_results(tmp_path: Path) -> None:
    ref = tmp_path / "ref"
    pool = InProcessServePool(_score, 3)
    _drive(_campaign(ref, pool, SEEDS), pool)
    root = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        _drive(_campaign(root, InProcessServePool(_score, 3), SEEDS),
               InProcessServePool(_score, 3, interrupt_after=50))
    assert all(summarize(root, f"run-{s}").status == "stopped" for s in SEEDS)
    again = InProcessServePool(_score, 3)
    _drive(_campaign(root, again, SEEDS), again)
    for seed in SEEDS:
        assert _by_id(root, f"run-{seed}") == _by_id(ref, f"run-{seed}")
    assert len(again.taken) < len(pool.taken)  # what the ledgers held was not evaluated again


def test_each_runs_jobs_carry_its_own_evaluation_time_limit(tmp_path: Path) -> None:
    sched = _campaign(tmp_path, InProcessServePool(_score, 1), (3, 4))
    sched.timeouts = {"run-3": 5.0}
    sched.start()
    try:
        limits = {}
        while (job := sched.take()) is not None:
            limits[job.tag] = job.timeout_s
    finally:
        sched.close(False)
    assert limits == {"run-3": 5.0, "run-4": None}  # None: the pool's own
