"""Every optimizer on the real service (a local Ray): a coordinator killed mid-run and resumed
ends like an uninterrupted run, and a multi-objective run's ledger keeps every objective."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from legbots_core.experiment.binding import strategy_settings
from legbots_core.experiment.campaign import parse_runs
from legbots_core.experiment.model import run_id, simulation_dict
from legbots_core.objectives import minimized, objectives_of
from legbots_core.scores import Status
from legbots_core.strategy.registry import new_strategy
from services import actors
from services.campaign.checks import check_run
from services.cli.app import app
from services.coordinator import Coordinator, Problem, rebuild_strategy
from services.evaluation import EvalRecord
from store import ledger as ledgers
from tests.services.test_service import by_id
from tests.support import TINY, kill_after_evaluations

CASES = {
    "tpe": 'name = "tpe"',
    "optuna-cmaes": 'name = "optuna-cmaes"',
    "random": 'name = "random"',
    "nsga2-two": 'name = "nsga2"',
}
"""Optimizer line of each case; ``-two`` cases search distance and energy."""


def experiment(case: str) -> str:
    text = TINY.replace("[optimizer]\n", f"[optimizer]\n{CASES[case]}\n")
    if case.endswith("-two"):
        text = text.replace('name = "walk"\n', 'name = "walk"\nobjectives = ["distance", '
                            '"energy"]\n')
    return text.replace('name = "tiny"', f'name = "tiny-{case}"')


def setup(case: str) -> tuple[str, Problem, Any]:
    (run,) = parse_runs(experiment(case), "tiny.toml")
    exp = run.experiment
    space, _ = check_run(run, {})
    problem = Problem(exp.robot.ref, space, exp.task.name, exp.task.duration_s,
                      simulation_dict(exp.simulation), exp.seed, exp.task.objectives)
    return run_id(exp), problem, strategy_settings(exp, space)


def run_to_end(root: Path, case: str) -> tuple[Any, list[dict]]:
    rid, problem, settings = setup(case)
    pool = actors.EvaluatorPool(rid, 2, store_root=str(root / "store"))
    try:
        strategy = Coordinator(rid, problem, settings, pool, root).run()
    finally:
        pool.close()
    return strategy.status, list(ledgers.read(root, rid).records)


CHILD = """
import sys
from pathlib import Path
from services import actors
from services.cli.app import app
from services.coordinator import Coordinator
from tests.services.test_optimizers import setup
actors.connect(sys.argv[1])
rid, problem, settings = setup(sys.argv[3])
pool = actors.EvaluatorPool(rid + "-child", 2, store_root=sys.argv[2] + "/store")
Coordinator(rid, problem, settings, pool, Path(sys.argv[2])).run()
"""


# On Ray for one single-objective Optuna strategy and the multi-objective one (the suite's
# time budget): every strategy's exact resume from a checkpoint after any generation is
# tested without Ray in tests/legbots_core/test_optimizers.py.
@pytest.mark.slow
@pytest.mark.parametrize("case", ["tpe", "nsga2-two"])
def test_a_killed_and_resumed_coordinator_ends_like_an_uninterrupted_one(
        ray_cluster: Any, tmp_path: Path, case: str) -> None:
    rid, _, _ = setup(case)
    reference, ref_records = run_to_end(tmp_path / "ref", case)
    root = tmp_path / "run"
    kill_after_evaluations([sys.executable, "-c", CHILD, ray_cluster.address, str(root), case],
                           root, rid)
    before = [r for r in ledgers.read(root, rid).records if r["type"] == "evaluation"]
    assert 7 <= len(before) < 15, "killed mid-run (the whole run makes 15)"
    resumed, records = run_to_end(root, case)
    ref_evals = [r for r in ref_records if r["type"] == "evaluation"]
    evals = [r for r in records if r["type"] == "evaluation"]
    assert resumed.best_f == reference.best_f and resumed.best_x == reference.best_x
    assert by_id(evals) == by_id(ref_evals) and len(by_id(evals)) == 15
    assert resumed.finished and resumed.evaluations == 15
    blob = ledgers.load_checkpoint(root, rid, "strategy")
    assert blob is not None and blob.startswith(b"LEGBOTS-STRATEGY-JSON\n")  # not a pickle


@pytest.mark.slow
def test_a_two_objective_run_tells_and_keeps_both_objectives(ray_cluster: Any,
                                                              tmp_path: Path) -> None:
    status, records = run_to_end(tmp_path, "nsga2-two")
    problem = next(r for r in records if r["type"] == "problem")
    assert problem["objectives"] == ["distance", "energy"]
    objs = objectives_of("walk", problem["objectives"])
    evals = [r for r in records if r["type"] == "evaluation"]
    vectors = [minimized(objs, r["status"], r["score"], r["terms"]) for r in evals]
    ok = [v for r, v in zip(evals, vectors, strict=True) if r["status"] == Status.OK]
    assert ok and all(v == (-r["terms"]["x_mm"], r["terms"]["energy_nms"])
                      for r, v in zip(evals, vectors, strict=True) if r["status"] == "ok")
    # the strategy's best is the first objective's best: the longest walk
    assert status.best_f == min(v[0] for v in vectors)
    # and what it was told is these vectors (its data checkpoint keeps each generation's)
    rid = next(r for r in records if r["type"] == "run")["run_id"]
    blob = ledgers.load_checkpoint(tmp_path, rid, "strategy")
    assert blob is not None
    told = [tuple(v) for g in json.loads(blob.split(b"\n", 1)[1])["generations"]
            for v in g["values"]]
    assert sorted(told) == sorted(vectors)


FRONT = experiment("nsga2-two").replace("[robot.fixed]\nBODY = 20\n", "[robot.fixed]\n") \
    .replace("max_evaluations = 15", "max_evaluations = 12")
"""The two-objective tiny run with BODY searched: robots of several sizes on the front."""


@pytest.fixture(scope="module")
def front_run(ray_cluster: Any, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The two-objective run submitted through the CLI, then analyzed."""
    tmp = tmp_path_factory.mktemp("front")
    exp = tmp / "front.toml"
    exp.write_text(FRONT)
    store = tmp / "store"
    runner = CliRunner()
    r = runner.invoke(app, ["submit", str(exp), "--store", str(store), "--quiet",
                            "--no-dashboard"])
    assert r.exit_code == 0, r.output
    (rid,) = ledgers.runs(store)
    out = tmp / "report"
    a = runner.invoke(app, ["analyze", rid, "--store", str(store), "--out", str(out),
                            "--no-simulate"])
    assert a.exit_code == 0, a.output
    b = runner.invoke(app, ["best", rid, "--store", str(store), "--json"])
    assert b.exit_code == 0, b.output
    # A terminal's default width: the ids stay whole even there.
    t = runner.invoke(app, ["best", rid, "--store", str(store)], env={"COLUMNS": "80"})
    assert t.exit_code == 0, t.output
    return {"store": store, "rid": rid, "out": out, "best": json.loads(b.output),
            "text": t.output}


@pytest.mark.slow
def test_best_lists_exactly_the_pareto_front_of_the_ledger(front_run: dict[str, Any]) -> None:
    evals = [r for r in ledgers.read(front_run["store"], front_run["rid"]).records
             if r["type"] == "evaluation" and r["status"] == "ok"]
    pts = {r["candidate_id"]: (r["terms"]["x_mm"], r["terms"]["energy_nms"]) for r in evals}
    # an independent oracle: further and cheaper, or as far and as cheap, is better
    brute = {c for c, (x, e) in pts.items()
             if not any(x2 >= x and e2 <= e and (x2, e2) != (x, e) for x2, e2 in pts.values())}
    listed = front_run["best"]["front"]["points"]
    assert {p["candidate_id"] for p in listed} == brute
    assert all(p["distance"] == pts[p["candidate_id"]][0] and
               p["energy"] == pts[p["candidate_id"]][1] for p in listed)
    assert [p["distance"] for p in listed] == sorted((p["distance"] for p in listed),
                                                     reverse=True)
    assert all(p["robot_size_mm"] is not None for p in listed)
    assert "Pareto front over distance, energy" in front_run["text"]
    assert all(p["candidate_id"] in front_run["text"] for p in listed)


@pytest.mark.slow
def test_analyze_draws_the_front_with_its_data(front_run: dict[str, Any]) -> None:
    rid = front_run["rid"]
    path = front_run["out"] / "data" / rid / "pareto_front.csv"
    with path.open() as f:
        rows = list(csv.DictReader(f))
    on = {r["candidate_id"] for r in rows if r["on_front"] == "1"}
    assert on == {p["candidate_id"] for p in front_run["best"]["front"]["points"]}
    assert all(float(r["robot_size_mm"]) > 0 for r in rows)
    page = (front_run["out"] / "index.html").read_text()
    assert "Pareto front" in page and "robot size" in page


@pytest.mark.parametrize("case", list(CASES))
def test_a_strategy_rebuilt_from_the_ledger_equals_the_one_it_replaces(case: str) -> None:
    """A missing checkpoint: the seeded strategy asks the recorded generations again and is
    told what the ledger holds (here records made up from each candidate's vector)."""
    _, problem, settings = setup(case)
    s = new_strategy(settings)
    records: list[dict[str, Any]] = []
    for _ in range(2):
        told = {}
        for c in s.ask():
            terms = {"x_mm": 100.0 * c.x[0], "energy_nms": 1.0 + c.x[1], "speed_mm_s": 1.0}
            rec = {"type": "evaluation", "candidate_id": c.id, "score": 1.0 - c.x[0],
                   "status": "ok", "terms": terms}
            records.append(rec)
            told[c.id] = problem.told(EvalRecord.from_ledger(rec))
        s.tell(told)
        records.append({"type": "generation"})
    rebuilt = rebuild_strategy(settings, problem, tuple(records))
    assert rebuilt.status == s.status and rebuilt.ask() == s.ask()
