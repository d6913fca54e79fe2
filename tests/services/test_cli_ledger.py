"""The CLI against ledgers that do not verify: replay fails on a score, submit refuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from services.cli.app import app
from services.evaluation import EvalRequest, WorkerContext, evaluate_request, single_blas_thread
from store import ledger as ledgers
from store.ledger import LedgerWriter
from store.ledger_chain import seal
from tests.services.test_service import setup

runner = CliRunner()
RUN = "replay-run"


def cli(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    return r.exit_code, " ".join(r.output.split())


@pytest.fixture(scope="module")
def replayable(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with one run whose ledger holds a real evaluation (0.3 s of r01 walking)."""
    root = tmp_path_factory.mktemp("replay")
    single_blas_thread()
    req = EvalRequest("r000.default.g0000.c000", "r01", {"L1": 60.0}, {"freq": 1.7}, "walk",
                      0.3)
    rec = evaluate_request(req, WorkerContext(str(root)))
    assert rec.status.value == "ok"
    with LedgerWriter(root, RUN) as log:
        log.append("problem", {"robot": req.robot, "task": req.task,
                               "duration_s": req.duration_s, "simulation": {},
                               "seed": req.seed})
        log.append("evaluation", {"candidate_id": req.candidate_id, "score": rec.score,
                                  "terms": rec.terms, "status": rec.status.value,
                                  "seed": req.seed, "params": {"L1": 60.0, "freq": 1.7}})
    return root


def _rewrite(path: Path, line: int, change: dict[str, object], reseal: bool) -> None:
    """Change fields of one ledger line; ``reseal``: recompute its digest (a forger)."""
    lines = path.read_bytes().splitlines()
    rec = {**json.loads(lines[line - 1]), **change}
    if reseal:
        rec = seal({k: v for k, v in rec.items() if k not in ("prev", "digest")}, rec["prev"])
    lines[line - 1] = json.dumps(rec, sort_keys=True, separators=(",", ":")).encode()
    path.write_bytes(b"\n".join(lines) + b"\n")


def _copy(src: Path, root: Path) -> Path:
    """A root holding a copy of the run's ledger (the robots are compiled again if needed)."""
    ledgers.run_dir(root, RUN).mkdir(parents=True)
    ledger = ledgers.run_dir(src, RUN) / ledgers.LEDGER
    (ledgers.run_dir(root, RUN) / ledgers.LEDGER).write_bytes(ledger.read_bytes())
    return root


def _replay(root: Path) -> tuple[int, str]:
    return cli("replay", RUN, "--best", "--fast", "--no-stream", "--store", str(root))


def test_replay_of_an_untouched_ledger_passes(replayable: Path) -> None:
    code, out = _replay(replayable)
    assert code == 0, out
    assert "score and terms bit-identical to the ledger" in out and "warning" not in out


@pytest.mark.parametrize("reseal", [False, True], ids=["hand-edit", "resealed"])
def test_replay_fails_when_the_ledger_score_differs(replayable: Path, tmp_path: Path,
                                                    reseal: bool) -> None:
    """The reported case: a better score written over the ledger's (terms left alone)."""
    root = _copy(replayable, tmp_path / "store")
    _rewrite(ledgers.run_dir(root, RUN) / ledgers.LEDGER, 2, {"score": 1e-05}, reseal)
    code, out = _replay(root)
    assert code == 1, out
    assert "(ledger 1e-05); score DIFFERS from the ledger, terms bit-identical" in out
    if reseal:  # a forged chain holds: the replay alone catches it
        assert "warning" not in out
    else:
        assert "ledger.jsonl line 2 (record 1): digest mismatch" in out


def test_submit_refuses_a_ledger_edited_by_hand_naming_the_line(tmp_path: Path,
                                                                tiny_experiment: Path) -> None:
    """Refused before anything runs (no Ray is needed to find out)."""
    exp = tiny_experiment
    store = tmp_path / "store"
    rid = setup()[0]
    with LedgerWriter(store, rid) as log:
        log.append("run", {"run_id": rid})
        log.append("evaluation", {"candidate_id": "r000.default.g0000.c000", "score": 0.2,
                                  "status": "ok"})
        log.append("generation", {"generation": 1, "stats": {}})
    _rewrite(ledgers.run_dir(store, rid) / ledgers.LEDGER, 2, {"score": 1e-05}, reseal=False)
    code, out = cli("submit", str(exp), "--store", str(store), "--quiet", "--no-dashboard")
    assert code == 2, out
    assert f"run {rid}: ledger " in out and "ledger.jsonl line 2 (record 1): digest mismatch" in out
    assert "--repair-ledger" in out and "Traceback" not in out
    assert not (ledgers.run_dir(store, rid) / f"{ledgers.LEDGER}.corrupt-1").exists()


def test_status_and_best_warn_of_a_ledger_that_does_not_verify(replayable: Path,
                                                               tmp_path: Path) -> None:
    root = _copy(replayable, tmp_path / "store")
    for cmd in ("status", "best"):
        code, out = cli(cmd, RUN, "--store", str(root))
        assert code == 0 and "warning" not in out, out
    _rewrite(ledgers.run_dir(root, RUN) / ledgers.LEDGER, 2, {"score": 1e-05}, reseal=False)
    for cmd in ("status", "best"):
        code, out = cli(cmd, RUN, "--store", str(root))
        assert code == 0, out
        assert f"warning: run {RUN}: ledger" in out and "line 2 (record 1): digest" in out


def test_a_run_is_named_by_the_beginning_of_its_id(replayable: Path) -> None:
    code, out = cli("best", "replay-r", "--store", str(replayable), "--json")
    assert code == 0 and json.loads(out)["run_id"] == RUN
    code, out = cli("status", "replay", "--store", str(replayable))
    assert code == 0 and RUN in out
    code, out = cli("replay", "replay-", "--best", "--fast", "--no-stream", "--store",
                    str(replayable))
    assert code == 0 and "bit-identical" in out, out


def test_an_unknown_or_ambiguous_run_is_one_error_line_with_the_candidates(
        replayable: Path, tmp_path: Path) -> None:
    code, out = cli("best", "replay-rum", "--store", str(replayable))
    assert code == 2 and out.startswith("error: no run 'replay-rum'")
    assert "(did you mean 'replay-run'?)" in out and "Traceback" not in out
    root = tmp_path / "two"
    for rid in (RUN, RUN + "-2"):
        ledgers.run_dir(root, rid).mkdir(parents=True)
        (ledgers.run_dir(root, rid) / ledgers.LEDGER).write_bytes(
            (ledgers.run_dir(replayable, RUN) / ledgers.LEDGER).read_bytes())
    code, out = cli("status", "replay-r", "--store", str(root))
    assert code == 2 and "is ambiguous" in out and f"{RUN}, {RUN}-2" in out
    code, out = cli("status", RUN, "--store", str(root))  # a whole id is never ambiguous
    assert code == 0


def _ledger(root: Path, rid: str, campaign: dict[str, object] | None, evaluations: int,
            finished: bool) -> None:
    """A run's ledger as a coordinator writes it: its ``run`` record (with ``campaign``
    when given), evaluations, and ``finished`` when it finished."""
    with LedgerWriter(root, rid) as log:
        log.append("run", {"run_id": rid, "robot": "r01", "task": "walk",
                           **({} if campaign is None else {"campaign": campaign})})
        for k in range(evaluations):
            log.append("evaluation", {"candidate_id": f"{rid}.c{k}", "score": 1.0 + k,
                                      "terms": {}, "status": "ok", "params": {}})
        if finished:
            log.append("finished", {})


def test_runs_groups_a_campaigns_runs_under_its_progress(tmp_path: Path) -> None:
    """A campaign of three runs (one finished, one stopped, one not begun) beside a run
    of an experiment file and a ledger from before runs recorded campaigns."""
    root = tmp_path / "store"
    c: dict[str, object] = {"name": "duo", "id": "duo-0123456789ab",
         "runs": {"duo-r01-walk": 4, "duo-r03-walk": 6, "duo-r05-walk": 5}}
    _ledger(root, "alone", None, 2, True)
    _ledger(root, "duo-r03-walk", c, 2, False)
    _ledger(root, "duo-r01-walk", c, 4, True)
    with LedgerWriter(root, "old") as log:  # no run record at all: an old ledger
        log.append("problem", {"robot": "r01", "task": "walk"})
    code, out = cli("runs", "--store", str(root), "--json")
    assert code == 0, out
    listed = json.loads(out)
    assert [r["run_id"] for r in listed] == ["alone", "duo-r01-walk", "duo-r03-walk", "old"]
    by = {r["run_id"]: r for r in listed}
    assert by["alone"]["campaign"] is None and by["old"]["campaign"] is None
    expected = {"id": "duo-0123456789ab", "name": "duo", "runs": 3, "runs_finished": 1,
                "runs_not_started": ["duo-r05-walk"], "evaluations": 6, "budget": 15}
    assert by["duo-r01-walk"]["campaign"] == by["duo-r03-walk"]["campaign"] == expected
    code, out = cli("runs", "--store", str(root))  # the test console: one line per run
    assert code == 0, out
    assert ("campaign duo: 1/3 runs finished (1 stopped, 1 not started), 6/15 evaluations "
            "duo-r01-walk finished") in out, out
    assert out.index("alone") < out.index("campaign duo") < out.index("duo-r03-walk") \
        < out.index("old")


def test_status_splits_the_worker_time_of_each_kind_of_record_the_service_writes(
        replayable: Path, tmp_path: Path) -> None:
    """A real evaluation's timings (evaluate_request's own: no actor, so no worker_s), a
    timeout as the pool records it, and a request the pool failed without running it."""
    root = tmp_path / "store"
    req = EvalRequest("r000.default.g0000.c000", "r01", {"L1": 60.0}, {"freq": 1.7}, "walk",
                      0.3)
    rec = evaluate_request(req, WorkerContext(str(root)))
    t = rec.timings_s
    with LedgerWriter(root, "timed") as log:
        log.append("problem", {"robot": req.robot, "task": req.task,
                               "duration_s": req.duration_s, "simulation": {},
                               "seed": req.seed})
        for cid, status, timings in (("c000", "ok", t), ("c001", "timeout", {"total_s": 2.5}),
                                     ("c002", "failed", {})):
            log.append("evaluation", {"candidate_id": f"r000.default.g0000.{cid}",
                                      "score": rec.score, "terms": rec.terms,
                                      "status": status, "seed": req.seed, "timings_s": timings,
                                      "params": {"L1": 60.0, "freq": 1.7}})
    code, out = cli("status", "timed", "--store", str(root), "--json")
    assert code == 0, out
    wt = json.loads(out)["worker_time"]
    assert wt["evaluations"] == 2 and wt["without_timings"] == 1
    assert wt["worker_s"] == pytest.approx(t["total_s"] + 2.5)
    assert wt["shares"]["unsplit"] == pytest.approx(2.5 / wt["worker_s"])
    assert wt["shares"]["simulation"] == pytest.approx(
        (t["sim_s"] - t.get("stream_s", 0.0)) / wt["worker_s"])
    assert wt["shares"]["compile"] == pytest.approx(t["compile_s"] / wt["worker_s"])
    assert {k: b["count"] for k, b in wt["by_status"].items()} == {"ok": 1, "timeout": 1}
    code, out = cli("status", "timed", "--store", str(root))
    assert code == 0, out
    assert "in 2 evaluations, 1 more without timings: simulation " in out
    assert "(unsplit: timed out or raised)" in out and "timeout 1 (median 2.50 s" in out
    # a ledger older than the timings: no line, and null in --json
    code, out = cli("status", RUN, "--store", str(replayable))
    assert code == 0 and "worker time" not in out
    code, out = cli("status", RUN, "--store", str(replayable), "--json")
    assert code == 0 and json.loads(out)["worker_time"] is None
