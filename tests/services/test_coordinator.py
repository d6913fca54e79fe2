"""The coordinator on an in-process pool (the ``Pool`` protocol, no Ray): what it asks,
decodes, records and tells, with a score that is a plain function of the request."""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from legbots_core.experiment import parse_experiment
from legbots_core.experiment_bind import bind, strategy_settings
from legbots_core.robot import parse_robot
from services.coordinator import Coordinator, Problem
from services.evaluation import EvalRequest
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

    def run(self, requests: list[dict[str, Any]],
            on_result: Callable[[dict[str, Any]], None] | None = None,
            on_event: Callable[[dict[str, Any]], None] | None = None
            ) -> dict[str, dict[str, Any]]:
        out = {}
        for r in requests:
            self.requests.append(r)
            req = EvalRequest.from_dict(r)
            rec = {"candidate_id": req.candidate_id, "score": self.score(req.robot_values),
                   "status": "ok", "terms": {}, "memo_key": req.memo_key(), "seed": req.seed}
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
