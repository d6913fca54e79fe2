"""The coordinator on an in-process pool (the ``Pool`` protocol, no Ray): what it asks,
decodes, records and tells, with a score that is a plain function of the request."""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from components import corpus
from legbots_core.experiment.binding import bind, strategy_settings
from legbots_core.experiment.parse import parse_experiment
from legbots_core.robot import parse_robot
from legbots_core.scores import Status, penalty
from services.coordinator import Coordinator, Problem
from services.evaluation import EvalRecord, EvalRequest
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
