"""Every optimizer on the real service (a local Ray): a coordinator killed mid-run and resumed
ends like an uninterrupted run, and a multi-objective run's ledger keeps every objective."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from legbots_core.experiment.binding import strategy_settings
from legbots_core.experiment.campaign import parse_runs
from legbots_core.experiment.model import run_id, simulation_dict
from legbots_core.objectives import minimized, objectives_of
from legbots_core.scores import Status
from services import actors
from services.cli.validate_cmd import check_run
from services.coordinator import Coordinator, Problem
from store import ledger as ledgers
from tests.services.test_service import by_id
from tests.support import TINY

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
from services.coordinator import Coordinator
from tests.services.test_optimizers import setup
actors.connect(sys.argv[1])
rid, problem, settings = setup(sys.argv[3])
pool = actors.EvaluatorPool(rid + "-child", 2, store_root=sys.argv[2] + "/store")
Coordinator(rid, problem, settings, pool, Path(sys.argv[2])).run()
"""


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_a_killed_and_resumed_coordinator_ends_like_an_uninterrupted_one(
        ray_cluster: Any, tmp_path: Path, case: str) -> None:
    rid, _, _ = setup(case)
    reference, ref_records = run_to_end(tmp_path / "ref", case)
    root = tmp_path / "run"
    child = subprocess.Popen([sys.executable, "-c", CHILD, ray_cluster.address, str(root), case],
                             cwd=Path(__file__).resolve().parents[2])
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # kill it once it has logged a few evaluations
            n = 0
            if rid in ledgers.runs(root):
                n = sum(1 for r in ledgers.read(root, rid).records if r["type"] == "evaluation")
            if n >= 7:
                break
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=30)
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
