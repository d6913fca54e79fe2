"""`legbots analyze` on a tiny real campaign (real Ray, PyBullet and store in a temp dir):
its data files hold the ledger's numbers, its page opens in Chromium without errors."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from services.cli.app import app
from services.runs import all_runs
from store import ledger as ledgers
from tests.services.cdp import CHROMIUM, chromium

runner = CliRunner()

CAMPAIGN = """
[campaign]
name = "tinyc"
robots = ["r01"]
tasks = ["walk", "walk-energy", "checkpoints"]

[[campaign.variant]]
name = "free"

[[campaign.variant]]
name = "lowfreq"
gait.fixed.freq = 0.5
gait.search = ["z", "dx", "lH"]

[experiment]
seed = 3

[robot.fixed]
BODY = 20
L1 = 45
L2 = 65
L3 = 75

[task]
duration_s = 0.3

[gait]
search = ["z", "freq", "dx", "lH"]

[simulation]
backlash = false

[optimizer]
restarts = 0
popsize = 4

[budget]
max_evaluations = 8

[workers]
count = 2

[streaming]
enabled = false
"""
"""Six runs of r01 (walk, walk-energy, checkpoints × free and 0.5 Hz), 8 evaluations of
0.3 s each: the campaign the report reads."""


def cli(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    return r.exit_code, r.output


@pytest.fixture(scope="module")
def campaign(ray_cluster: Any, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The tiny campaign submitted through the CLI, then analyzed into ``out``."""
    tmp = tmp_path_factory.mktemp("analyze")
    exp = tmp / "tinyc.toml"
    exp.write_text(CAMPAIGN)
    store = str(tmp / "store")
    code, submitted = cli("submit", str(exp), "--store", store, "--no-dashboard")
    assert code == 0, submitted
    out = tmp / "report"
    code, analyzed = cli("analyze", "tinyc", "--store", store, "--out", str(out))
    assert code == 0, analyzed
    return {"store": store, "out": out, "submitted": submitted, "analyzed": analyzed,
            "file": exp}


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _ledger(store: str, run: str, kind: str) -> list[dict[str, Any]]:
    return [r for r in ledgers.read(Path(store), run).records if r.get("type") == kind]


@pytest.mark.slow
def test_submit_without_a_terminal_prints_a_line_per_generation_in_physical_units(
        campaign: dict[str, Any]) -> None:
    lines = [ln for ln in campaign["submitted"].splitlines() if ": generation 1 " in ln]
    assert len(lines) == 6, campaign["submitted"][-3000:]  # one per run, long before its end
    walk = next(ln for ln in lines if "-walk-free-" in ln)
    assert "/8 evaluations, best x " in walk and " mm/s" in walk and "(score " in walk
    cp = next(ln for ln in lines if "-checkpoints-free-" in ln)
    assert "/4 waypoints" in cp


@pytest.mark.slow
def test_runs_and_status_json_give_the_ledger_best_in_physical_units(
        campaign: dict[str, Any]) -> None:
    store = campaign["store"]
    code, out = cli("runs", "--store", store, "--json")
    assert code == 0, out
    got = {r["run_id"]: r for r in json.loads(out)}
    assert len(got) == 6
    for s in all_runs(Path(store)):
        assert s.best is not None
        b = got[s.run_id]["best"]
        assert b["score"] == s.best["score"] and b["candidate_id"] == s.best["candidate_id"]
        for key in ("x_mm", "speed_mm_s", "energy_nms", "impulse_ns", "reached"):
            assert b[key] == s.best["terms"].get(key), (s.run_id, key)
    walk = next(r for r in got if "-walk-free-" in r)
    code, out = cli("status", walk, "--store", store, "--json")
    assert code == 0, out
    st = json.loads(out)
    gens = _ledger(store, walk, "generation")
    assert [g["sigma"] for g in st["generations"]] == [g["stats"]["sigma"] for g in gens]
    assert st["generations"][-1]["best_so_far"]["x_mm"] == st["best"]["x_mm"]
    # where the evaluation time went: the evaluators' own timings, every evaluation
    evals = _ledger(store, walk, "evaluation")
    wt = st["worker_time"]
    assert wt["evaluations"] == len(evals) == st["evaluations"]
    assert wt["worker_s"] == pytest.approx(sum(e["timings_s"]["worker_s"] for e in evals))
    sims = sum(e["timings_s"]["sim_s"] - e["timings_s"].get("stream_s", 0.0) for e in evals)
    assert wt["shares"]["simulation"] == pytest.approx(sims / wt["worker_s"])
    assert all(v >= 0.0 for v in wt["shares"].values()), wt["shares"]
    assert wt["shares"]["unsplit"] == 0.0 and wt["without_timings"] == 0  # nothing failed
    assert sum(b["count"] for b in wt["by_status"].values()) == len(evals)

    def kind(e: dict[str, Any]) -> str:  # a crawler: an ok walk with C of 1 N·s or more
        crawls = e["status"] == "ok" and e["terms"].get("impulse_ns", 0.0) >= 1.0
        return "crawling" if crawls else str(e["status"])

    for name, b in wt["by_status"].items():
        mine = [e["timings_s"]["worker_s"] for e in evals if kind(e) == name]
        assert b["count"] == len(mine) and b["total_s"] == pytest.approx(sum(mine)), name


@pytest.mark.slow
def test_the_report_data_files_hold_the_ledger_numbers(campaign: dict[str, Any]) -> None:
    out, store = campaign["out"], campaign["store"]
    runs = ledgers.runs(Path(store))
    assert len(runs) == 6
    for run in runs:
        evals = _ledger(store, run, "evaluation")
        rows = _csv(out / "data" / run / "evaluations.csv")
        assert [float(r["score"]) for r in rows] == [e["score"] for e in evals]
        assert [r["status"] for r in rows] == [e["status"] for e in evals]
        best = math.inf
        for r, e in zip(rows, evals, strict=True):
            best = min(best, e["score"])
            assert float(r["best_so_far_score"]) == best
            if e["status"] == "ok" and "x_mm" in e["terms"]:
                assert float(r["x_mm"]) == e["terms"]["x_mm"]
        gens = _csv(out / "data" / run / "generations.csv")
        stats = [g["stats"] for g in _ledger(store, run, "generation")]
        assert [float(g["sigma"]) for g in gens] == [s["sigma"] for s in stats]
        assert [float(g["generation_median_score"]) for g in gens] == [
            s["generation_median"] for s in stats]
        assert sum(int(g["n_ok"]) for g in gens) == sum(e["status"] == "ok" for e in evals)
        # the worker time: the evaluators' own timings, by part and by status
        calls = sum(e["timings_s"]["worker_s"] for e in evals)
        data = out / "data" / run
        parts = {r["part"]: float(r["seconds"]) for r in _csv(data / "worker_parts.csv")}
        assert sum(parts.values()) == pytest.approx(calls)
        assert parts["compile"] == pytest.approx(sum(e["timings_s"]["compile_s"]
                                                     for e in evals))
        by = _csv(data / "worker_by_status.csv")
        assert sum(int(r["evaluations"]) for r in by) == len(evals)
        assert sum(float(r["total_s"]) for r in by) == pytest.approx(calls)
        # the re-simulated best: 0.3 s at 50 Hz, four legs, and the ledger's score exactly
        gait = _csv(out / "data" / run / "gait.csv")
        assert len(gait) == 15 and len(gait[0]) == 5
        assert {"0", "1"} >= {v for r in gait for k, v in r.items() if k != "t_s"}
        assert len(_csv(out / "data" / run / "feet.csv")) == 4 * 15
    page = (out / "index.html").read_text()
    assert page.count("its score is the ledger&#x27;s, bit for bit") == 6
    assert "DIFFERS" not in page
    assert page.count("<details><summary>worker time: ") == 6
    assert "<td>lH</td><td>" in page and "raised locus: height" in page  # units, meanings


@pytest.mark.slow
def test_a_campaign_file_names_its_runs(campaign: dict[str, Any], tmp_path: Path) -> None:
    code, out = cli("analyze", str(campaign["file"]), "--store", campaign["store"], "--out",
                    str(tmp_path / "r"), "--no-simulate")
    assert code == 0, out
    page = (tmp_path / "r" / "index.html").read_text()
    assert page.count("<h2 id='tinyc-r01-") == 6 and "--no-simulate" in page


@pytest.mark.slow
def test_the_campaign_claims_say_too_few_runs_where_runs_are_missing(
        campaign: dict[str, Any]) -> None:
    d = campaign["out"] / "data" / "campaign"
    page = (campaign["out"] / "index.html").read_text()
    for k in range(1, 7):
        assert len(list(d.glob(f"claim{k}_*.csv"))) == 1
    # one robot: the paired comparisons need three
    assert page.count("too few runs</span>") >= 3
    rows = _csv(d / "claim3_posture_height.csv")
    assert len(rows) == 3  # r01 walk, walk-energy and checkpoints, free and at 0.5 Hz
    store = campaign["store"]
    for r in rows:
        for col in ("free", "low_frequency"):
            best = min((e for e in _ledger(store, r[f"run_{col}"], "evaluation")
                        if e["status"] == "ok"), key=lambda e: e["score"])
            assert float(r[f"{col}_mm"]) == best["params"]["z"]
    corpus = _csv(d / "claim6_corpus.csv")
    walk = next(s for s in all_runs(Path(store)) if "-walk-free-" in s.run_id)
    assert walk.best is not None
    assert corpus[0]["robot"] == "r01" and float(corpus[0]["x_mm"]) >= walk.best["terms"]["x_mm"]


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_the_report_opens_in_chromium_without_console_errors(campaign: dict[str, Any],
                                                            tmp_path: Path) -> None:
    page_file = campaign["out"] / "index.html"
    with chromium(tmp_path / "profile") as page:
        page.call("Page.navigate", url=page_file.as_uri())
        for _ in range(100):
            if page.evaluate("document.readyState") == "complete":
                break
        images = page.evaluate("Array.from(document.images).map(i => i.complete && "
                               "i.naturalWidth > 0)")
        title = page.evaluate("document.title")
        errors = page.errors()
    assert errors == []
    assert images and all(images) and len(images) >= 6 * 9
    assert title == "legbots analyze: tinyc"


def test_analyze_refuses_an_unknown_run_and_a_missing_recording(tmp_path: Path) -> None:
    (tmp_path / "store").mkdir()
    code, out = cli("analyze", "no-such-run", "--store", str(tmp_path / "store"))
    assert code == 2 and "no-such-run" in out and "Traceback" not in out
    code, out = cli("analyze", "x", "--recording", str(tmp_path / "none.zarr"), "--store",
                    str(tmp_path / "store"))
    assert code == 2 and "none.zarr" in out and "Traceback" not in out


def test_a_run_with_no_ok_evaluation_is_reported_not_fatal(tmp_path: Path) -> None:
    """An all-infeasible run (its ledger as the coordinator writes it): every figure of
    the run that has data, the best 'not drawn', the claims too few runs but the last."""
    from store.ledger import LedgerWriter

    store = tmp_path / "store"
    with LedgerWriter(store, "bad-000000000000") as log:
        log.append("run", {"run_id": "bad-000000000000", "robot": "r01", "task": "walk",
                           "experiment": {"gait": {}}})
        log.append("problem", {"robot": "r01", "task": "walk", "duration_s": 0.3,
                               "simulation": {}, "seed": 1})
        for k in range(3):
            log.append("evaluation", {
                "candidate_id": f"r000.default.g0000.c00{k}", "generation": 0,
                "params": {"z": 10.0 * k, "freq": 1.0}, "score": 4.1e9 + k,
                "terms": {"overlap_depth_mm": 6.0 + k, "overlap_pairs": 1.0},
                "status": "infeasible", "error": None})
        log.generation(1, {"run": 0, "regime": "default", "popsize": 3, "sigma": 0.2,
                           "evaluations": 3, "best_f": 4.1e9, "generation_best": 4.1e9,
                           "generation_median": 4.1e9 + 1})
    code, out = cli("analyze", "bad", "--store", str(store), "--out", str(tmp_path / "r"))
    assert code == 0, out
    page = (tmp_path / "r" / "index.html").read_text()
    assert "best evaluation not drawn" in page and "no successful evaluation" in page
    assert "infeasible: 1 link pair interpenetrates 6.0 mm deep" in page  # why, in words
    assert page.count("too few runs</span>") == 5  # and r01 did not walk:
    assert "0 of 1 robots with a walk run walk" in page and "not reproduced</span>" in page
    rows = _csv(tmp_path / "r" / "data" / "bad-000000000000" / "generations.csv")
    assert rows[0]["n_infeasible"] == "3" and float(rows[0]["failure_rate"]) == 1.0


@pytest.mark.slow
def test_a_recording_of_the_best_is_drawn_instead_of_simulating_again(
        campaign: dict[str, Any], tmp_path: Path) -> None:
    store = campaign["store"]
    run = next(r for r in ledgers.runs(Path(store)) if "-walk-free-" in r)
    rec = tmp_path / "best.zarr"
    code, out = cli("replay", run, "--fast", "--no-stream", "--record", str(rec), "--store",
                    store)
    assert code == 0 and rec.exists(), out
    code, out = cli("analyze", run, "--recording", str(rec), "--store", store, "--out",
                    str(tmp_path / "r"))
    assert code == 0, out
    page = (tmp_path / "r" / "index.html").read_text()
    assert f"({rec}): its score is the ledger&#x27;s, bit for bit" in page
    assert not (tmp_path / "r" / "data" / run / "best.zarr").exists()  # not simulated here
    ours = _csv(tmp_path / "r" / "data" / run / "path.csv")
    theirs = _csv(campaign["out"] / "data" / run / "path.csv")
    assert ours == theirs  # the same trajectory, read back
