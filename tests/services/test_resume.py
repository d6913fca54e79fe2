"""Resuming from a ledger (a real local Ray): rebuilt checkpoints, refused and repaired
ledgers, every run ending like the uninterrupted one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from legbots_core.strategy.cmaes import Strategy
from services import actors
from services.cli.app import app
from services.coordinator import Coordinator, Progress, rebuild_strategy
from store import ledger as ledgers
from store.ledger import LedgerCorrupt
from tests.services.test_service import by_id, run_to_end, setup


@pytest.fixture(scope="module")
def reference(ray_cluster: Any, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, dict]:
    """(status, candidate id -> score) of the tiny run, uninterrupted."""
    status, evals = run_to_end(tmp_path_factory.mktemp("reference"), 2)
    return status, by_id(evals)


def _coordinator(root: Path, stop_after: int | None = None) -> tuple[Coordinator, Any]:
    """A coordinator of the tiny run (stopping after ``stop_after`` generations) and its pool."""
    rid, problem, settings = setup()
    pool = actors.EvaluatorPool(rid, 2, store_root=str(root / "store"))
    holder: list[Coordinator] = []

    def stop(p: Progress) -> None:
        if stop_after is not None and p.generation >= stop_after:
            holder[0].stop()

    holder.append(Coordinator(rid, problem, settings, pool, root, on_progress=stop))
    return holder[0], pool


def _run(root: Path, stop_after: int | None = None) -> Coordinator:
    coord, pool = _coordinator(root, stop_after)
    try:
        coord.run()
    finally:
        pool.close()
    return coord


def _blob(root: Path, rid: str) -> Path:
    rec = [r for r in ledgers.read(root, rid).records if r["type"] == "checkpoint"][-1]
    return ledgers.run_dir(root, rid) / "blobs" / f"strategy-{rec['sha256'][:16]}.bin"


@pytest.mark.slow
def test_a_rebuilt_strategy_equals_the_checkpoint_it_replaces(ray_cluster: Any,
                                                              tmp_path: Path) -> None:
    rid, problem, settings = setup()
    _run(tmp_path, stop_after=2)
    records = ledgers.verify(tmp_path, rid).records
    assert sum(r["type"] == "generation" for r in records) == 2
    blob = ledgers.load_checkpoint(tmp_path, rid, "strategy")
    assert blob is not None
    rebuilt = rebuild_strategy(settings, problem, records)
    restored = Strategy.restore(blob)
    # The pickled bytes cannot be compared: pycma keeps wall-clock timers and an archive
    # keyed by per-process hashes. The state is compared by what it does: the same
    # status, and the same generations asked for as long as both are told the same.
    assert rebuilt.status == restored.status
    while not restored.finished:
        asked = rebuilt.ask()
        assert asked == restored.ask()
        values = {c.id: sum((v - 0.3) ** 2 for v in c.x) for c in asked}
        rebuilt.tell(values)
        restored.tell(values)
    assert rebuilt.finished and rebuilt.status == restored.status
    # one generation fewer is another state: the comparison can tell them apart
    first = next(i for i, r in enumerate(records) if r["type"] == "generation")
    short = rebuild_strategy(settings, problem, records[:first + 1])
    assert short.status != Strategy.restore(blob).status
    assert short.ask() != Strategy.restore(blob).ask()


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["deleted", "corrupted"])
def test_a_run_resumed_without_its_checkpoint_ends_like_an_uninterrupted_one(
        reference: tuple[Any, dict], tmp_path: Path, damage: str) -> None:
    rid = setup()[0]
    _run(tmp_path, stop_after=2)
    blob = _blob(tmp_path, rid)
    if damage == "deleted":
        blob.unlink()
    else:
        blob.write_bytes(blob.read_bytes()[:-7] + b"garbage")
    coord = _run(tmp_path)
    assert coord.rebuilt is not None and ("missing" if damage == "deleted" else "corrupt") \
        in coord.rebuilt
    status, ref = reference
    got = ledgers.verify(tmp_path, rid)
    assert got.fault is None  # the chain goes on through the resume
    evals = [r for r in got.records if r["type"] == "evaluation"]
    assert by_id(evals) == ref and len(evals) == len(ref)  # nothing evaluated twice
    # 5 + 4 + 4 evaluations, then the closing generation spends the last 2 of the 15
    assert [r["generation"] for r in got.records if r["type"] == "generation"] == [1, 2, 3, 4]
    assert coord.progress.best_score == status.best_f
    final = Strategy.restore(ledgers.load_checkpoint(tmp_path, rid, "strategy") or b"")
    assert final.status.best_f == status.best_f and final.status.best_x == status.best_x


@pytest.mark.slow
def test_a_hand_edited_ledger_is_refused_then_repaired_on_request(
        reference: tuple[Any, dict], tmp_path: Path, tiny_experiment: Path) -> None:
    """The reported case: an evaluation's score made the best by hand, then resubmitted."""
    exp = tiny_experiment
    store = tmp_path / "store"
    rid = setup()[0]
    _run(store, stop_after=2)
    path = ledgers.run_dir(store, rid) / ledgers.LEDGER
    lines = path.read_bytes().splitlines()
    n = [i for i, ln in enumerate(lines) if json.loads(ln)["type"] == "evaluation"][7]
    rec = json.loads(lines[n])  # an evaluation of the second generation
    rec["score"] = -1e9
    lines[n] = json.dumps(rec, sort_keys=True, separators=(",", ":")).encode()
    path.write_bytes(b"\n".join(lines) + b"\n")
    coord, pool = _coordinator(store)
    try:
        with pytest.raises(LedgerCorrupt, match=rf"ledger.jsonl line {n + 1} \(record {n}\)"):
            coord.run()
    finally:
        pool.close()
    runner = CliRunner()
    args = ["submit", str(exp), "--store", str(store), "--quiet", "--no-dashboard"]
    r = runner.invoke(app, args)
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and f"line {n + 1} (record {n}): digest mismatch" in out, out
    r = runner.invoke(app, [*args, "--repair-ledger"])
    out = " ".join(r.output.split())
    assert r.exit_code == 0, out
    assert f"warning: run {rid}: ledger" in out and f"resuming from the {n} records" in out
    assert "strategy was rebuilt from the ledger" in out  # its checkpoint record was cut
    kept = (ledgers.run_dir(store, rid) / f"{ledgers.LEDGER}.corrupt-1").read_bytes()
    assert json.loads(kept.splitlines()[n])["score"] == -1e9  # what was cut, kept
    got = ledgers.verify(store, rid)
    evals = [r for r in got.records if r["type"] == "evaluation"]
    assert got.fault is None and by_id(evals) == reference[1]
    assert -1e9 not in by_id(evals).values()
