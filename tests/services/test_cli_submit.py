"""`legbots submit`, `runs`, `status`, `best` through the CLI (a real local Ray)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from services.cli.app import app
from tests.support import TINY

runner = CliRunner()

TINY_CAMPAIGN = ('[campaign]\nname = "camp"\nrobots = ["r01"]\ntasks = ["walk"]\n'
                 "seeds = [5, 6]\n" + TINY.replace('name = "tiny"\n', "")
                 .replace('id = "r01"\n', "").replace('name = "walk"\n', "")
                 .replace("seed = 5\n", ""))
"""The tiny experiment as a campaign of two runs (seeds 5 and 6): camp-r01-walk-s5, -s6."""


def run(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    return r.exit_code, " ".join(r.output.split())


@pytest.mark.slow
def test_submit_then_runs_status_and_best(ray_cluster: Any, tmp_path: Path,
                                          tiny_experiment: Path) -> None:
    exp = tiny_experiment
    store = str(tmp_path / "store")
    code, out = run("submit", str(exp), "--store", store, "--quiet", "--no-dashboard")
    assert code == 0, out
    assert "15 evaluations" in out and "legbots best tiny-" in out
    rid = out.split("legbots best ")[1].split()[0]
    resolved = str(Path(store).resolve())
    assert f"legbots best {rid} --store {resolved}" in out  # the follow-up keeps the store
    code, out = run("runs", "--store", store)
    assert code == 0 and rid in out and "finished" in out and "r01" in out
    code, out = run("status", rid, "--store", store)
    assert code == 0 and "15 evaluations" in out
    assert " mm/s, E " in out and " N·s (score " in out  # the best in physical units
    assert " s in 15 evaluations: simulation " in out and "by status" in out
    code, out = run("best", rid, "--store", store)
    assert code == 0
    assert "legbots evaluate r01" in out and "--gait-set" in out and "--set" in out
    # every parameter with its unit and meaning, the best in physical units first
    assert "Hz" in out and "stride frequency" in out and "raised locus: height" in out
    assert " x " in out and " mm/s, E " in out and " N·s" in out
    # Submitting again resumes the finished run: nothing is evaluated twice.
    code, out = run("submit", str(exp), "--store", store, "--quiet", "--no-dashboard")
    assert code == 0 and "(resumed)" in out and "15 evaluations" in out
    assert "finished already, nothing to evaluate" in out  # and no Ray was started for it


@pytest.mark.parametrize(("args", "needle"), [
    (["submit", "does-not-exist.toml"], "does-not-exist.toml"),
    (["best", "no-such-run", "--store", "{tmp}"], "no-such-run"),
    (["status", "no-such-run", "--store", "{tmp}"], "no-such-run"),
])
def test_bad_input_exits_2_without_traceback(tmp_path: Path, args: list[str],
                                             needle: str) -> None:
    code, out = run(*[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert code == 2, out
    assert needle in out and "Traceback" not in out


def test_an_unreachable_cluster_address_exits_2(tiny_experiment: Path) -> None:
    exp = tiny_experiment
    code, out = run("submit", str(exp), "--address", "http://127.0.0.1:9")
    assert code == 2, out
    assert "127.0.0.1:9" in out and "Traceback" not in out


@pytest.mark.slow
def test_a_run_is_not_resumed_after_its_robot_file_changed(ray_cluster: Any, tmp_path: Path,
                                                           tiny_experiment: Path) -> None:
    # The run id names the robot file, not what it says: resuming after an edit would
    # mix two robots in one ledger. Comments do not count; parameters, nodes and the
    # default gait do.
    robot = tmp_path / "mine.toml"
    robot.write_text((Path(__file__).parents[2] / "components" / "robots" / "r01.toml")
                     .read_text())
    exp = tmp_path / "mine-exp.toml"
    exp.write_text(tiny_experiment.read_text().replace('id = "r01"', 'path = "mine.toml"'))
    store = str(tmp_path / "store")
    args = ("submit", str(exp), "--store", store, "--quiet", "--no-dashboard")
    code, out = run(*args)
    assert code == 0 and "15 evaluations" in out, out
    robot.write_text(robot.read_text() + "\n# a comment changes nothing\n")
    code, out = run(*args)
    assert code == 0 and "finished already" in out, out
    assert "[gait]" not in robot.read_text()
    robot.write_text(robot.read_text() + "\n[gait]\nlX = 0.25\n")  # another default gait
    code, out = run(*args)
    assert code == 2, out
    assert "file changed since the run started" in out and "--restart" in out
    assert "Traceback" not in out


@pytest.mark.slow
def test_a_finished_run_continues_with_a_larger_budget_keeping_its_ledger(
        ray_cluster: Any, tmp_path: Path, tiny_experiment: Path) -> None:
    from store import ledger as ledgers

    store = tmp_path / "store"
    args = ("--store", str(store), "--quiet", "--no-dashboard")
    code, out = run("submit", str(tiny_experiment), *args)
    assert code == 0 and "15 evaluations" in out, out
    short = out.split("legbots best ")[1].split()[0]
    kept = (ledgers.run_dir(store, short) / ledgers.LEDGER).read_bytes()
    bigger = tmp_path / "tiny-30.toml"
    bigger.write_text(tiny_experiment.read_text().replace("max_evaluations = 15",
                                                          "max_evaluations = 30"))
    code, out = run("submit", str(bigger), *args, "--continue")
    assert code == 0, out
    long = out.split("legbots best ")[1].split()[0]
    assert long != short and f"continues run {short}: its 15 evaluations" in out
    evals = int(out.split(f"{long}: ")[1].split()[0])
    assert 15 < evals <= 30
    first = [r for r in ledgers.verify(store, short).records if r["type"] == "evaluation"]
    got = ledgers.verify(store, long)
    assert got.fault is None
    cont = [r for r in got.records if r["type"] == "evaluation"]
    key = ("candidate_id", "params", "scores", "status")
    assert [[r[k] for k in key] for r in cont[:15]] == [[r[k] for k in key] for r in first]
    assert len({r["candidate_id"] for r in cont}) == len(cont) == evals
    assert (ledgers.run_dir(store, short) / ledgers.LEDGER).read_bytes() == kept  # untouched
    code, out = run("submit", str(bigger), *args)  # the continued run is that file's run
    assert code == 0 and "finished already" in out and f"{evals} evaluations" in out, out
    code, out = run("runs", "--store", str(store))
    assert code == 0 and short in out and long in out
    # a run of its own file, not begun, with --continue and nothing to continue: exit 2
    other = tmp_path / "other.toml"
    other.write_text(bigger.read_text().replace('name = "tiny"', 'name = "other"'))
    code, out = run("submit", str(other), *args, "--continue")
    assert code == 2 and "no run of experiment 'other'" in out and "Traceback" not in out


@pytest.mark.slow
def test_a_campaigns_runs_go_together_on_one_pool_and_give_what_each_gives_alone(
        ray_cluster: Any, tmp_path: Path) -> None:
    from store import ledger as ledgers

    campaign = tmp_path / "camp.toml"
    campaign.write_text(TINY_CAMPAIGN)
    code, out = run("submit", str(campaign), "--store", str(tmp_path / "together"),
                    "--quiet", "--no-dashboard")
    assert code == 0, out
    assert out.count("(shared by 2 runs)") == 2
    rids = [w for w in out.split() if w.startswith("camp-r01-walk-s")]
    rids = sorted({r.rstrip(":") for r in rids if r.count("-") == 4})
    assert len(rids) == 2, out
    for rid, seed in zip(rids, ("5", "6"), strict=True):
        alone = tmp_path / f"alone-{seed}.toml"  # the same run, as an experiment of its own
        alone.write_text(TINY.replace('name = "tiny"', f'name = "camp-r01-walk-s{seed}"')
                         .replace("seed = 5", f"seed = {seed}"))
        store = tmp_path / f"alone-{seed}"
        code, out = run("submit", str(alone), "--store", str(store), "--quiet",
                        "--no-dashboard")
        assert code == 0 and f"legbots best {rid}" in out, out  # the same run id

        def evals(root: Path, rid: str = rid) -> dict[str, Any]:
            return {r["candidate_id"]: (r["params"], r["scores"], r["status"])
                    for r in ledgers.verify(root, rid).records if r["type"] == "evaluation"}

        assert evals(tmp_path / "together") == evals(store) and len(evals(store)) == 15


def test_a_campaign_whose_runs_use_two_stores_exits_2_before_ray(tmp_path: Path) -> None:
    campaign = tmp_path / "two.toml"
    campaign.write_text(TINY_CAMPAIGN.replace("seeds = [5, 6]\n", "")
                        + "".join(f'\n[[campaign.variant]]\nname = "{v}"\n'
                                  f'store.root = "{tmp_path / v}"\n' for v in ("a", "b")))
    code, out = run("submit", str(campaign), "--quiet", "--no-dashboard")
    assert code == 2 and "2 stores" in out and "Traceback" not in out, out
