"""The ledger's digest chain: every record sealed, edits and garbage named, repair explicit.

Every test runs on a local root (``ledger.jsonl``) and on an S3 root served by a local
moto server (record objects merged into segments at checkpoints).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from store import ledger
from store.ledger import CheckpointError, LedgerCorrupt, LedgerError, LedgerRoot, LedgerWriter
from store.ledger_chain import GENESIS, digest_of
from store.roots import open_root


@pytest.fixture
def root(store_url: tuple[str, dict[str, str]]) -> Iterator[LedgerRoot]:
    url, env = store_url
    yield Path(url) if not env else open_root(url, json.loads(env["LEGBOTS_STORE_OPTIONS"]))


def _write(r: LedgerRoot, run_id: str, n: int, checkpoint_at: int | None = None) -> None:
    """``n`` evaluation records (and a checkpoint, which merges record objects, after
    record ``checkpoint_at``)."""
    with LedgerWriter(r, run_id) as w:
        for i in range(n):
            w.append("evaluation", {"candidate_id": f"c{i}", "score": 0.5 + i, "params": {}})
            if i == checkpoint_at:
                w.checkpoint("strategy", b"state %d" % i)


def _lines_of(r: LedgerRoot, run_id: str) -> list[tuple[str, int]]:
    """(key or path, first seq) of every object holding ledger lines."""
    if isinstance(r, Path):
        return [(str(ledger.run_dir(r, run_id) / ledger.LEDGER), 0)]
    names = r.children(f"runs/{run_id}/ledger")
    return [(f"runs/{run_id}/ledger/{n}", int(n.split("-")[0])) for n in names]


def _edit(r: LedgerRoot, run_id: str, seq: int,
          change: Callable[[bytes], bytes | None]) -> None:
    """Rewrite (None: delete) record ``seq`` where it is stored (every copy), by hand."""
    for where, first in _lines_of(r, run_id):
        data = Path(where).read_bytes() if isinstance(r, Path) else r.read_many([where])[where]
        lines = data.split(b"\n")
        last = first + len(lines) - 2
        if not first <= seq <= last:
            continue
        new = change(lines[seq - first])
        lines[seq - first:seq - first + 1] = [] if new is None else [new]
        out = b"\n".join(lines)
        if isinstance(r, Path):
            Path(where).write_bytes(out)
        else:
            r.write(where, out)


def _set_score(score: float) -> Callable[[bytes], bytes]:
    def change(line: bytes) -> bytes:
        rec = json.loads(line)
        rec["score"] = score
        return json.dumps(rec, sort_keys=True, separators=(",", ":")).encode()
    return change


def test_every_record_is_sealed_and_chained_to_the_one_before(root: LedgerRoot) -> None:
    _write(root, "r", 3, checkpoint_at=1)
    recs = ledger.read(root, "r").records
    assert [x["type"] for x in recs] == ["evaluation", "evaluation", "checkpoint", "evaluation"]
    assert recs[0]["prev"] == GENESIS
    assert all(b["prev"] == a["digest"] for a, b in itertools.pairwise(recs))
    assert all(x["digest"] == digest_of(x) for x in recs)
    got = ledger.verify(root, "r")
    assert got.fault is None and got.records == recs


def test_the_chain_continues_across_a_resumed_writer(root: LedgerRoot) -> None:
    _write(root, "r", 3, checkpoint_at=0)  # S3: a merged segment and one-record objects
    with LedgerWriter(root, "r") as w:
        assert w.seq == 4 and w.records == ledger.read(root, "r").records
        w.append("worker", {"worker": 1, "event": "died"})  # a type the writer never heard of
        w.checkpoint("strategy", b"again")
    with LedgerWriter(root, "r") as w:
        w.append("evaluation", {"candidate_id": "c9", "score": 1.0})
    got = ledger.verify(root, "r")
    assert got.fault is None and [x["seq"] for x in got.records] == list(range(7))
    assert got.records[4]["type"] == "worker"
    assert got.records[4]["prev"] == got.records[3]["digest"]


def test_a_score_edited_by_hand_is_named_and_refused_on_resume(root: LedgerRoot) -> None:
    _write(root, "r", 5, checkpoint_at=2)  # seq 3 is the checkpoint, 4 and 5 follow it
    _edit(root, "r", 2, _set_score(1e-05))  # still valid JSON, just a better score
    got = ledger.verify(root, "r")
    assert got.fault is not None and got.fault.seq == 2
    assert "digest mismatch" in got.fault.reason and got.fault.where.endswith("line 3")
    assert [x["seq"] for x in got.records] == [0, 1]
    with pytest.raises(LedgerCorrupt, match=r"line 3 \(record 2\): digest mismatch") as e:
        LedgerWriter(root, "r")
    assert "\n" not in str(e.value)
    assert not ledger.writer_active(root, "r")  # the refused writer let go of the run
    assert ledger.verify(root, "r").fault == got.fault  # and changed nothing


def test_a_garbage_line_in_the_middle_is_named(root: LedgerRoot) -> None:
    _write(root, "r", 4)
    _edit(root, "r", 1, lambda line: b"\x00\x17 not json")
    fault = ledger.verify(root, "r").fault
    assert fault is not None and fault.seq == 1 and fault.reason == "not a JSON object"
    assert fault.where.endswith("line 2")  # S3: the writer merged its records on closing
    with pytest.raises(LedgerCorrupt, match="not a JSON object"):
        LedgerWriter(root, "r")


def test_a_removed_record_breaks_the_chain(root: LedgerRoot) -> None:
    _write(root, "r", 4)
    _edit(root, "r", 1, lambda line: None)
    fault = ledger.verify(root, "r").fault
    assert fault is not None and fault.seq == 1 and "broken chain" in fault.reason


def test_a_torn_last_line_is_tolerated_and_dropped(root: LedgerRoot) -> None:
    _write(root, "r", 3)
    torn = b'{"type":"evaluation","seq":3,"candidate_id":"c3","sco'
    if isinstance(root, Path):
        with open(ledger.run_dir(root, "r") / ledger.LEDGER, "ab") as f:
            f.write(torn)
    else:
        root.write(f"runs/r/ledger/{3:012d}-{3:012d}.jsonl", torn)
    got = ledger.verify(root, "r")
    assert got.fault is None and got.torn == len(torn) and len(got.records) == 3
    with LedgerWriter(root, "r") as w:
        assert w.torn_dropped == len(torn) and w.seq == 3 and w.repaired is None
        w.append("evaluation", {"candidate_id": "c3", "score": 3.5})
    got = ledger.verify(root, "r")
    assert got.fault is None and got.torn == 0 and len(got.records) == 4


def test_a_complete_garbage_last_line_is_a_fault_not_a_torn_line(root: LedgerRoot) -> None:
    _write(root, "r", 3)
    _edit(root, "r", 2, lambda line: b"garbage")
    fault = ledger.verify(root, "r").fault
    assert fault is not None and fault.seq == 2 and fault.reason == "not a JSON object"


def test_repair_sets_the_ledger_aside_and_continues_from_the_last_good_record(
        root: LedgerRoot) -> None:
    _write(root, "r", 6, checkpoint_at=3)
    before = ledger.read(root, "r").records
    _edit(root, "r", 2, _set_score(1e-05))
    with LedgerWriter(root, "r", repair=True) as w:
        assert w.repaired is not None
        fault, aside = w.repaired
        assert fault.seq == 2 and "digest mismatch" in fault.reason
        assert w.seq == 2 and w.records == before[:2]
        w.append("evaluation", {"candidate_id": "c2", "score": 2.5})
    got = ledger.verify(root, "r")
    assert got.fault is None and [x["seq"] for x in got.records] == [0, 1, 2]
    assert got.records[2]["prev"] == before[1]["digest"]
    if isinstance(root, Path):  # the copy is the whole ledger as it was found
        assert re.search(r"ledger\.jsonl\.corrupt-1$", aside)
        kept = Path(aside).read_bytes().splitlines()
        assert len(kept) == 7 and json.loads(kept[2])["score"] == 1e-05
    else:
        assert aside.endswith("runs/r/ledger.corrupt-1")
        assert root.children("runs/r/ledger.corrupt-1")  # the objects, as they were found
        assert ledger.runs(root) == ["r"]
    # a second repair keeps the first copy
    _edit(root, "r", 1, lambda line: b"junk")
    with LedgerWriter(root, "r", repair=True) as w:
        assert w.repaired is not None and w.repaired[1].endswith("corrupt-2")


def test_a_ledger_written_before_the_chain_is_refused(root: LedgerRoot) -> None:
    _write(root, "r", 2)
    def legacy(line: bytes) -> bytes:
        rec = json.loads(line)
        del rec["digest"], rec["prev"]
        return json.dumps(rec).encode()
    _edit(root, "r", 0, legacy)
    _edit(root, "r", 1, legacy)
    with pytest.raises(LedgerCorrupt, match=r"record 0\): no digest"):
        LedgerWriter(root, "r")


def test_callers_cannot_set_the_fields_the_writer_seals(tmp_path: Path) -> None:
    with LedgerWriter(tmp_path, "r") as w:
        for field in ("digest", "prev", "seq", "type"):
            with pytest.raises(LedgerError, match="the ledger writer sets them"):
                w.append("note", {field: "x"})
        assert w.seq == 0


def test_a_checkpoint_record_names_its_blob_digest_and_a_swapped_blob_is_refused(
        root: LedgerRoot) -> None:
    with LedgerWriter(root, "r") as w:
        w.checkpoint("strategy", b"the state")
    (rec,) = ledger.verify(root, "r").records
    assert rec["sha256"] == hashlib.sha256(b"the state").hexdigest()
    blob = f"strategy-{rec['sha256'][:16]}.bin"
    if isinstance(root, Path):
        (ledger.run_dir(root, "r") / "blobs" / blob).write_bytes(b"another state")
    else:
        root.write(f"runs/r/blobs/{blob}", b"another state")
    with pytest.raises(CheckpointError, match="corrupt"):
        ledger.load_checkpoint(root, "r")
