"""Run ledgers: append-only, single writer, torn last line dropped, readable while written."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from legbots_core.cache import CacheError
from store import ledger
from store.ledger import LedgerError, LedgerWriter
from tests.store.conftest import child_env

ROBOT = "ab" * 32


def _evaluate(w: LedgerWriter, i: int) -> int:
    return w.evaluation(candidate_id=f"g0-c{i}", generation=0, params={"L1": 40.0 + i},
                        scores={"distance_m": -0.1 * i, "energy_Nms": 1.5},
                        status="ok", timings_s={"compile": 0.01, "simulate": 0.4},
                        robot_address=ROBOT, seed=1234 + i, code_version="0.1.0+abc")


def test_records_round_trip_in_order(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "run-1") as w:
        for i in range(3):
            assert _evaluate(w, i) == i
        assert w.generation(0, {"best": -0.2, "median": -0.1, "sigma": 0.3}) == 3
    recs = ledger.read(tmp_path, "run-1").records
    assert [r["seq"] for r in recs] == [0, 1, 2, 3]
    assert [r["type"] for r in recs] == ["evaluation"] * 3 + ["generation"]
    assert recs[1]["params"] == {"L1": 41.0} and recs[1]["robot_address"] == ROBOT
    assert recs[2]["seed"] == 1236 and recs[2]["code_version"] == "0.1.0+abc"
    assert recs[3]["stats"]["sigma"] == 0.3
    assert ledger.runs(tmp_path) == ["run-1"]
    assert ledger.referenced_addresses(tmp_path) == {ROBOT}


def test_a_torn_last_line_is_dropped_without_harming_earlier_records(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "r") as w:
        for i in range(5):
            _evaluate(w, i)
    path = ledger.run_dir(tmp_path, "r") / ledger.LEDGER
    intact = path.read_bytes()
    with open(path, "ab") as f:  # a writer killed in the middle of a record
        f.write(b'{"type":"evaluation","seq":5,"candidate_id":"g0-c5","par')
    got = ledger.read(tmp_path, "r")
    assert [r["seq"] for r in got.records] == [0, 1, 2, 3, 4]
    assert got.torn > 0 and got.skipped == 0
    with LedgerWriter(tmp_path, "r") as w:  # the resumed writer truncates the torn tail
        assert w.torn_dropped == got.torn
        assert _evaluate(w, 5) == 5
    data = path.read_bytes()
    assert data.startswith(intact)
    recs = ledger.read(tmp_path, "r").records
    assert [r["seq"] for r in recs] == [0, 1, 2, 3, 4, 5]
    assert recs[5]["candidate_id"] == "g0-c5"


def test_a_writer_killed_while_appending_loses_at_most_its_last_record(tmp_path: Path) -> None:
    script = ("import sys, time\nfrom pathlib import Path\nfrom store.ledger import LedgerWriter\n"
              "w = LedgerWriter(Path(sys.argv[1]), 'k')\n"
              "for i in range(10**9):\n"
              "    w.generation(i, {'pad': 'x' * 5000})\n"
              "    print(i, flush=True) if i == 20 else None\n")
    p = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], stdout=subprocess.PIPE,
                         text=True, env=child_env({}))
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "20"
        # readable while the run goes on
        mid = ledger.read(tmp_path, "k")
        assert len(mid.records) >= 21
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    after = ledger.read(tmp_path, "k")
    seqs = [r["seq"] for r in after.records]
    assert seqs == list(range(len(seqs))) and len(seqs) >= len(mid.records)
    assert after.skipped == 0
    with LedgerWriter(tmp_path, "k") as w:  # the kernel released the dead writer's lock
        assert w.seq == len(seqs)


def test_reading_continues_from_an_offset(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "live") as w:
        _evaluate(w, 0)
        first = ledger.read(tmp_path, "live")
        _evaluate(w, 1)
        _evaluate(w, 2)
        more = ledger.read(tmp_path, "live", first.offset)
    assert [r["seq"] for r in first.records] == [0]
    assert [r["seq"] for r in more.records] == [1, 2]


def test_there_is_a_single_writer_per_run(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "solo"), pytest.raises(LedgerError, match="another process"):
        LedgerWriter(tmp_path, "solo")
    with LedgerWriter(tmp_path, "solo") as w:  # released on close
        assert w.seq == 0


def test_checkpoints_are_blobs_verified_on_load(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "cp") as w:
        assert ledger.load_checkpoint(tmp_path, "cp") is None
        w.checkpoint("gen-000001", b"\x00state-1")
        w.checkpoint("gen-000002", b"\x00state-2" * 100)
    assert ledger.load_checkpoint(tmp_path, "cp") == b"\x00state-2" * 100
    assert ledger.load_checkpoint(tmp_path, "cp", "gen-000001") == b"\x00state-1"
    rec = ledger.read(tmp_path, "cp").records[-1]
    assert rec["sha256"] == hashlib.sha256(b"\x00state-2" * 100).hexdigest()
    blob = ledger.run_dir(tmp_path, "cp") / "blobs" / "gen-000002.bin"
    blob.write_bytes(b"tampered")
    with pytest.raises(LedgerError, match="corrupt"):
        ledger.load_checkpoint(tmp_path, "cp")
    with LedgerWriter(tmp_path, "cp") as w, pytest.raises(LedgerError, match="invalid"):
        w.checkpoint("../escape", b"")


def test_non_finite_and_numpy_values_are_recorded_as_json(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "nan") as w:
        w.generation(1, {"best": float("nan"), "x": np.float32(0.5), "v": np.arange(2),
                         "t": (1, 2)})
    line = (ledger.run_dir(tmp_path, "nan") / ledger.LEDGER).read_text()
    assert json.loads(line)["stats"] == {"best": None, "x": 0.5, "v": [0, 1], "t": [1, 2]}


@pytest.mark.parametrize("bad", ["../x", "..", "", "a/b", ".hidden", "x" * 81, "a\nb"])
def test_run_ids_cannot_escape_the_root(tmp_path: Path, bad: str) -> None:
    with pytest.raises(LedgerError, match="invalid run id"):
        LedgerWriter(tmp_path, bad)
    with pytest.raises(LedgerError, match="invalid run id"):
        ledger.read(tmp_path, bad)


def test_a_bad_robot_address_is_refused(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "r") as w, pytest.raises(CacheError, match="invalid address"):
        w.evaluation(candidate_id="c", params={}, scores={}, status="ok", timings_s={},
                     robot_address="../../etc", seed=0, code_version="x")
