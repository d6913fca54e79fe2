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


def test_the_runs_settings_become_evaluate_options_that_read_back_as_the_same_settings(
) -> None:
    """``legbots best`` prints ``--no-backlash`` and ``--sim-set`` for every setting off its
    default; ``legbots evaluate`` reads them back into the very settings of the run."""
    from dataclasses import replace

    from services.cli.evaluate_cmd import simulation_table
    from services.cli.runs_cmd import simulation_args

    base = SimSettings()
    variants = [base, SimSettings(max_start_overlap_mm=None, ik="stochastic", start="posture"),
                replace(base, physics=replace(base.physics, backlash=False, friction=0.8125,
                                              self_collision=False, solver_iterations=80)),
                replace(base, servo=replace(base.servo, tau_max_nm=0.1 + 0.2,
                                            brake_on_torque=not base.servo.brake_on_torque)),
                replace(base, control_hz=100.0, max_contact_n=5e3)]
    for s in variants:
        args = simulation_args(json.loads(json.dumps(simulation_dict(s))))
        items = [args[i + 1] for i, a in enumerate(args) if a == "--sim-set"]
        assert len(items) + ("--no-backlash" in args) == sum(
            1 for k, v in simulation_dict(s).items() if k != "servo"
            and simulation_dict(base)[k] != v) + sum(
            1 for k, v in simulation_dict(s)["servo"].items()
            if simulation_dict(base)["servo"][k] != v)  # only what differs
        assert sim_settings(simulation_table(items, "--no-backlash" in args)) == s


def test_sim_set_is_read_as_the_workers_read_a_request() -> None:
    res = runner.invoke(app, ["evaluate", "r01", "--duration", "0.1", "--sim-set", "frictoin=0.8"])
    out = " ".join(res.output.split())
    assert res.exit_code == 2 and "Traceback" not in out
    assert "--sim-set: simulation.frictoin: unknown key (did you mean 'friction'?)" in out
    res = runner.invoke(app, ["evaluate", "r01", "--duration", "0.1", "--sim-set",
                              "servo.tau_max_nm=500"])
    assert res.exit_code == 2 and "simulation.servo.tau_max_nm" in res.output
    assert "(0, 100]" in res.output

    from services.evaluation import EvalRequest, WorkerContext, evaluate_request

    res = runner.invoke(app, ["evaluate", "r01", "--duration", "0.2", "--sim-set", "friction=0.8",
                              "--sim-set", "servo.tau_max_nm=0.4", "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.output[res.output.index("{"):])
    rec = evaluate_request(EvalRequest("c", "r01", {}, {}, "walk", 0.2,
                                       {"friction": 0.8, "servo": {"tau_max_nm": 0.4}}),
                           WorkerContext())
    assert got["score"] == rec.score and got["terms"] == json.loads(json.dumps(rec.terms))
