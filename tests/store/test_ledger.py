"""Run ledgers: append-only, single writer, torn last record dropped, readable while written.

Every test runs on a local root (a directory: one ``ledger.jsonl`` under ``flock``) and
on an S3 root served by a local moto server (record objects, a lease).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from legbots_core.cache import CacheError
from store import ledger, ledger_objects
from store.artifacts import Store
from store.ledger import LedgerError, LedgerRoot, LedgerWriter
from store.roots import open_root
from tests.store.conftest import child_env

ROBOT = "ab" * 32


@pytest.fixture
def root(store_url: tuple[str, dict[str, str]]) -> Iterator[tuple[LedgerRoot, dict[str, str]]]:
    """(a fresh root, the environment a child process needs to open it)."""
    url, env = store_url
    if not env:
        yield Path(url), env
        return
    yield open_root(url, json.loads(env["LEGBOTS_STORE_OPTIONS"])), env


def _evaluate(w: LedgerWriter, i: int) -> int:
    return w.evaluation(candidate_id=f"g0-c{i}", generation=0, params={"L1": 40.0 + i},
                        scores={"distance_m": -0.1 * i, "energy_Nms": 1.5},
                        status="ok", timings_s={"compile": 0.01, "simulate": 0.4},
                        robot_address=ROBOT, seed=1234 + i, code_version="0.1.0+abc")


def _append_torn(r: LedgerRoot, run_id: str, seq: int, torn: bytes) -> None:
    """What a writer killed in the middle of a record leaves."""
    if isinstance(r, Path):
        with open(ledger.run_dir(r, run_id) / ledger.LEDGER, "ab") as f:
            f.write(torn)
    else:  # an object PUT is atomic on S3; a non-atomic fsspec filesystem could tear one
        r.write(f"runs/{run_id}/ledger/{seq:012d}-{seq:012d}.jsonl", torn)


def test_records_round_trip_in_order(root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "run-1") as w:
        for i in range(3):
            assert _evaluate(w, i) == i
        assert w.generation(0, {"best": -0.2, "median": -0.1, "sigma": 0.3}) == 3
        assert ledger.writer_active(r, "run-1")
    assert not ledger.writer_active(r, "run-1")
    recs = ledger.read(r, "run-1").records
    assert [x["seq"] for x in recs] == [0, 1, 2, 3]
    assert [x["type"] for x in recs] == ["evaluation"] * 3 + ["generation"]
    assert recs[1]["params"] == {"L1": 41.0} and recs[1]["robot_address"] == ROBOT
    assert recs[2]["seed"] == 1236 and recs[2]["code_version"] == "0.1.0+abc"
    assert recs[3]["stats"]["sigma"] == 0.3
    assert ledger.runs(r) == ["run-1"] and ledger.exists(r, "run-1")
    assert ledger.referenced_addresses(r) == {ROBOT}
    ledger.remove(r, "run-1")
    assert ledger.runs(r) == [] and not ledger.exists(r, "run-1")


def test_a_torn_last_record_is_dropped_without_harming_earlier_ones(
        root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "r") as w:
        for i in range(5):
            _evaluate(w, i)
    intact = [x["candidate_id"] for x in ledger.read(r, "r").records]
    _append_torn(r, "r", 5, b'{"type":"evaluation","seq":5,"candidate_id":"g0-c5","par')
    got = ledger.read(r, "r")
    assert [x["seq"] for x in got.records] == [0, 1, 2, 3, 4]
    assert got.torn > 0 and got.skipped == 0
    with LedgerWriter(r, "r") as w:  # the resumed writer drops the torn tail and goes on
        assert w.torn_dropped == got.torn and w.seq == 5
        assert _evaluate(w, 5) == 5
    recs = ledger.read(r, "r").records
    assert [x["seq"] for x in recs] == [0, 1, 2, 3, 4, 5]
    assert [x["candidate_id"] for x in recs][:5] == intact and recs[5]["candidate_id"] == "g0-c5"
    assert ledger.read(r, "r").torn == 0


KILLED = ("import json, os, sys\nfrom store.ledger import LedgerWriter\n"
          "from store.roots import open_root\n"
          "w = LedgerWriter(open_root(sys.argv[1]), 'k')\n"
          "for i in range(10**9):\n"
          "    w.generation(i, {'pad': 'x' * 5000})\n"
          "    if i % 7 == 6:\n"
          "        w.checkpoint('strategy', b'state %d' % i)\n"
          "    print(i, flush=True) if i == 20 else None\n")


@pytest.mark.slow
def test_a_writer_killed_while_appending_loses_at_most_its_last_record(
        root: tuple[LedgerRoot, dict[str, str]], store_url: tuple[str, dict[str, str]]) -> None:
    r, env = root
    p = subprocess.Popen([sys.executable, "-c", KILLED, store_url[0]], stdout=subprocess.PIPE,
                         text=True, env=child_env(env))
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "20"
        mid = ledger.read(r, "k")  # readable while the run goes on
        assert len(mid.records) >= 21
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    after = ledger.read(r, "k")
    seqs = [x["seq"] for x in after.records]
    assert seqs == list(range(len(seqs))) and len(seqs) >= len(mid.records)
    assert after.skipped == 0
    # the kernel released the dead writer's lock; its lease names a dead process
    with LedgerWriter(r, "k") as w:
        assert w.seq == len(seqs)
        w.checkpoint("strategy", b"resumed")
    assert [x["seq"] for x in ledger.read(r, "k").records] == list(range(len(seqs) + 1))
    assert ledger.load_checkpoint(r, "k") == b"resumed"


def test_reading_continues_from_an_offset(root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "live") as w:
        _evaluate(w, 0)
        first = ledger.read(r, "live")
        _evaluate(w, 1)
        _evaluate(w, 2)
        more = ledger.read(r, "live", first.offset)
        w.checkpoint("strategy", b"s")  # merges the record objects of an object store
        _evaluate(w, 4)
        rest = ledger.read(r, "live", more.offset)
    assert [x["seq"] for x in first.records] == [0]
    assert [x["seq"] for x in more.records] == [1, 2]
    assert [x["seq"] for x in rest.records] == [3, 4]
    assert [x["seq"] for x in ledger.read(r, "live").records] == [0, 1, 2, 3, 4]


def test_there_is_a_single_writer_per_run(root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "solo"), pytest.raises(LedgerError, match="another process"):
        LedgerWriter(r, "solo")
    with LedgerWriter(r, "solo") as w:  # released on close
        assert w.seq == 0


def test_checkpoints_are_blobs_verified_on_load(root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "cp") as w:
        assert ledger.load_checkpoint(r, "cp") is None
        w.checkpoint("gen-000001", b"\x00state-1")
        w.checkpoint("gen-000002", b"\x00state-2" * 100)
    assert ledger.load_checkpoint(r, "cp") == b"\x00state-2" * 100
    assert ledger.load_checkpoint(r, "cp", "gen-000001") == b"\x00state-1"
    rec = ledger.read(r, "cp").records[-1]
    assert rec["sha256"] == hashlib.sha256(b"\x00state-2" * 100).hexdigest()
    blob = f"gen-000002-{rec['sha256'][:16]}.bin"  # named by its content
    if isinstance(r, Path):
        (ledger.run_dir(r, "cp") / "blobs" / blob).write_bytes(b"tampered")
    else:
        r.write(f"runs/cp/blobs/{blob}", b"tampered")
    with pytest.raises(LedgerError, match="corrupt"):
        ledger.load_checkpoint(r, "cp")
    with LedgerWriter(r, "cp") as w, pytest.raises(LedgerError, match="invalid"):
        w.checkpoint("../escape", b"")


def test_a_crash_between_a_checkpoint_blob_and_its_record_keeps_the_previous_one(
        root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "c") as w:
        w.checkpoint("strategy", b"generation 1")
        w.checkpoint("strategy", b"generation 2")
        w._sink.blob("strategy-" + hashlib.sha256(b"3").hexdigest()[:16], b"3")  # then: crash
    assert ledger.load_checkpoint(r, "c") == b"generation 2"
    names = (sorted(p.name for p in (ledger.run_dir(r, "c") / "blobs").iterdir())
             if isinstance(r, Path) else r.children("runs/c/blobs"))
    sha2 = hashlib.sha256(b"generation 2").hexdigest()[:16]
    assert f"strategy-{sha2}.bin" in names and len(names) == 2  # generation 1's blob is gone


def test_a_writer_that_lost_its_lease_stops_instead_of_overwriting(
        s3_store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
    r = s3_store.root
    monkeypatch.setattr(ledger_objects, "LEASE_S", 0.6)
    a = LedgerWriter(r, "paused")
    _evaluate(a, 0)
    a._sink._stop.set()  # A is paused: no renewal...
    a._sink._thread.join()
    time.sleep(0.8)  # ...beyond its lease
    assert not ledger.writer_active(r, "paused")
    with LedgerWriter(r, "paused") as b:  # the run is resubmitted
        assert b.seq == 1
        _evaluate(b, 1)
        with pytest.raises(LedgerError, match="lost its lease"):
            _evaluate(a, 1)  # A wakes up: it must not write seq 1 over B's
        _evaluate(b, 2)
    a.close()
    recs = ledger.read(r, "paused").records
    assert [x["seq"] for x in recs] == [0, 1, 2]
    assert [x["candidate_id"] for x in recs] == ["g0-c0", "g0-c1", "g0-c2"]


def test_object_store_records_are_merged_at_checkpoints(s3_store: Store) -> None:
    r = s3_store.root
    with LedgerWriter(r, "m") as w:
        for i in range(4):
            _evaluate(w, i)
        assert len(r.children("runs/m/ledger")) == 4  # one object per record
        w.checkpoint("strategy", b"s")
        assert r.children("runs/m/ledger") == ["000000000000-000000000004.jsonl"]
        _evaluate(w, 5)
    # a lone record since the last merge stays one object
    assert r.children("runs/m/ledger") == ["000000000000-000000000004.jsonl",
                                           "000000000005-000000000005.jsonl"]
    assert r.children("runs/m") == ["blobs", "ledger"]  # the lease is gone with the writer
    assert [x["seq"] for x in ledger.read(r, "m").records] == list(range(6))


def test_non_finite_and_numpy_values_are_recorded_as_json(
        root: tuple[LedgerRoot, dict[str, str]]) -> None:
    r, _ = root
    with LedgerWriter(r, "nan") as w:
        w.generation(1, {"best": float("nan"), "x": np.float32(0.5), "v": np.arange(2),
                         "t": (1, 2)})
    (rec,) = ledger.read(r, "nan").records
    assert rec["stats"] == {"best": None, "x": 0.5, "v": [0, 1], "t": [1, 2]}


@pytest.mark.parametrize("bad", ["../x", "..", "", "a/b", ".hidden", "x" * 81, "a\nb"])
def test_run_ids_cannot_escape_the_root(tmp_path: Path, bad: str) -> None:
    for r in (tmp_path, open_root(f"memory://ledger-{os.getpid()}")):
        with pytest.raises(LedgerError, match="invalid run id"):
            LedgerWriter(r, bad)
        with pytest.raises(LedgerError, match="invalid run id"):
            ledger.read(r, bad)


def test_a_bad_robot_address_is_refused(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "r") as w, pytest.raises(CacheError, match="invalid address"):
        w.evaluation(candidate_id="c", params={}, scores={}, status="ok", timings_s={},
                     robot_address="../../etc", seed=0, code_version="x")
