"""``legbots evaluate``: an infeasible candidate gets its own verdict; settings carry the limit."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from legbots_core.experiment.model import simulation_dict
from legbots_core.scores import PENALTIES, Status
from legbots_core.sim.episode import SimSettings
from services.cli.app import app
from services.evaluation import sim_settings

runner = CliRunner()


def test_a_posture_inside_the_body_is_reported_infeasible_not_simulated() -> None:
    res = runner.invoke(app, ["evaluate", "r01", "--gait-set", "x=0.2", "--gait-set", "y=0.2",
                              "--gait-set", "z=0", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output[res.output.index("{"):])
    assert out["status"] == "infeasible" and out["terms"]["steps"] == 0
    assert PENALTIES[Status.INFEASIBLE] < out["score"] < PENALTIES[Status.TIMEOUT]
    assert out["verdict"].startswith(f"infeasible: {out['terms']['overlap_pairs']:.0f} link "
                                     f"pairs interpenetrate")
    assert "not simulated" in out["verdict"]


def test_a_request_table_turns_the_check_off_as_the_file_does() -> None:
    off = SimSettings(max_start_overlap_mm=None)
    table = simulation_dict(off)
    assert table["max_start_overlap_mm"] is False
    assert sim_settings(table) == off
    assert sim_settings(simulation_dict(SimSettings())).max_start_overlap_mm == 5.0


def test_a_bad_gait_file_names_its_line_and_key_and_suggests_a_name(tmp_path: Path) -> None:
    f = tmp_path / "gait.toml"
    f.write_text("# r01\n[gait]\nfreq = 1.0\nlh = 30\n")
    res = runner.invoke(app, ["evaluate", "r01", "--gait", str(f), "--duration", "0.1"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert f"{f}:4: gait.lh: unknown parameter (did you mean 'lH'?)" in " ".join(
        res.output.split())
    f.write_text("z = 900\n")
    res = runner.invoke(app, ["evaluate", "r01", "--gait", str(f), "--duration", "0.1"])
    assert res.exit_code == 2 and f"{f}:1: z: 900.0 is outside [0, 300] mm" in " ".join(
        res.output.split())


def test_a_request_with_an_unknown_simulation_key_fails_naming_it_not_dropping_it() -> None:
    """The worker's hop reads the table as the experiment reader does: a misspelt key
    used to be dropped, and the evaluation ran with the default friction."""
    from services.evaluation import EvalRequest, WorkerContext, evaluate_request

    req = EvalRequest("c", "r01", {}, {}, "walk", 0.1, {"frictoin": 0.9})
    rec = evaluate_request(req, WorkerContext())
    assert rec.status is Status.FAILED and rec.score == PENALTIES[Status.FAILED]
    assert rec.error is not None
    assert "request: simulation.frictoin: unknown key (did you mean 'friction'?)" in rec.error


def test_bad_set_and_gait_set_values_are_errors_not_failed_evaluations() -> None:
    """Checked before the evaluation runs: exit 2 naming the parameter, no traceback."""
    for args, needle in ((["--gait-set", "freq=9"], "parameter 'freq': 9.0 is outside [0, 4] Hz"),
                         (["--gait-set", "p7=0.5"], "parameter 'p7': unknown parameter"),
                         (["--set", "L1=1000"], "L1: 1000 mm is outside its range")):
        res = runner.invoke(app, ["evaluate", "r01", "--duration", "0.1", *args])
        out = " ".join(res.output.split())
        assert res.exit_code == 2 and needle in out and "Traceback" not in out, out
