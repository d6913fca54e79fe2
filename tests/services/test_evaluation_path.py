"""One evaluation path: a run's best, replayed, evaluated again and replayed by the viewer,
gives the ledger row's score and terms bit for bit (a real local Ray, PyBullet, a store)."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from services.cli.app import app
from services.evaluation import ledger_request
from services.replay import pick_evaluation
from store import ledger as ledgers
from store.roots import open_root

runner = CliRunner()


def run(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    return r.exit_code, r.output


def as_logged(x: Any) -> Any:
    """A value as the ledger holds it (through JSON)."""
    return json.loads(json.dumps(x))


EVALUATOR = """
import json, sys
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
ctx = WorkerContext(sys.argv[1])
req = EvalRequest("r000.default.g0000.c000", "r01", {"L1": 61.0}, {"freq": 1.7}, "walk", 0.2)
rec = evaluate_request(req, ctx)
robot, address, _ = ctx.robot("r01", {"L1": 61.0})
again = WorkerContext(sys.argv[1]).stored(address)  # the record and its parts, read back
read = again is not None and again.links == robot.links and all(  # every mesh, decoded
    (again.meshes[k].faces == robot.meshes[k].faces).all() for k in robot.meshes)
print(json.dumps({"status": rec.status.value, "read": read,
                  "loaded": sorted(m for m in ("trimesh", "scipy", "networkx", "zarr")
                                   if m in sys.modules)}))
"""


def test_an_evaluator_loads_no_mesh_exporter_or_zarr(tmp_path: Path) -> None:
    """What an evaluator does (compile into a store, simulate, read a robot back) needs
    neither trimesh nor zarr: each would cost every worker's start 0.8 and 0.25 s."""
    got = subprocess.run([sys.executable, "-c", EVALUATOR, str(tmp_path / "store")],
                         capture_output=True, text=True, timeout=300, check=True,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])})
    out = json.loads(got.stdout.strip().splitlines()[-1])
    assert out["status"] == "ok" and out["read"] is True and out["loaded"] == [], out


@pytest.mark.slow
def test_a_runs_best_replays_and_evaluates_to_its_ledger_row(ray_cluster: Any, tmp_path: Path,
                                                             tiny_experiment: Path) -> None:
    store = str(tmp_path / "store")
    code, out = run("submit", str(tiny_experiment), "--store", store, "--quiet",
                    "--no-dashboard")
    assert code == 0, out
    rid = out.split("legbots best ")[1].split()[0]
    problem, row = pick_evaluation(ledgers.read(open_root(store), rid).records, rid, None)
    assert row["status"] == "ok" and row["terms"]

    # legbots replay: the ledger's request through the workers' path
    code, out = run("replay", rid, "--best", "--fast", "--no-stream", "--store", store)
    assert code == 0, out
    assert "score and terms bit-identical to the ledger" in " ".join(out.split())

    # legbots evaluate, as `legbots best` prints it: the same record again
    code, out = run("best", rid, "--store", store, "--json")
    assert code == 0, out
    cmd = shlex.split(json.loads(out)["replay"])
    assert cmd[:3] == ["legbots", "evaluate", "r01"] and "--no-backlash" in cmd
    code, out = run(*cmd[1:], "--store", store, "--json")
    assert code == 0, out
    got = json.loads(out[out.index("{"):])
    assert got["status"] == "ok"
    assert as_logged(got["score"]) == row["score"]
    assert as_logged(got["terms"]) == row["terms"]

    # the viewer's replay of the run's best
    from services.viewer import Compiler  # viser loads only here

    req = ledger_request(problem, row)
    rep = Compiler(store).replay(rid, {"best_request": req.as_dict(),
                                       "best_score": row["score"]})
    assert as_logged(rep.score) == row["score"] == rep.expected
    assert rep.times[-1] == pytest.approx(req.duration_s, abs=0.05)  # the whole episode


def test_a_request_reads_back_from_its_dict_and_nothing_else() -> None:
    """The dict a viewer gets (a progress's best request) is read strictly: a key the
    request does not have is named, not dropped."""
    from legbots_core.errors import LegbotsError
    from services.evaluation import EvalRequest

    req = EvalRequest("r000.default.g0001.c002", "r01", {"L1": 60.0}, {"freq": 1.7}, "walk",
                      0.3, {"backlash": False, "servo": {"tau_max_nm": 0.4}}, 3)
    d = as_logged(req.as_dict())
    assert EvalRequest.from_dict(d) == req and EvalRequest.from_dict(d).memo_key() == req.memo_key()
    with pytest.raises(LegbotsError, match=r"^evaluation request: unknown key 'sed' \(keys: "):
        EvalRequest.from_dict({**d, "sed": 4})
    with pytest.raises(LegbotsError, match=r"missing key 'robot'"):
        EvalRequest.from_dict({k: v for k, v in d.items() if k != "robot"})
