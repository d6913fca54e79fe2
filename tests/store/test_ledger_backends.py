"""One behaviour contract for every ledger backend, and ledgers written before read the same.

Each test runs on the local backend (a directory) and on the object-store backend (an
S3 root served by a local moto server), through the protocol of
:mod:`store.ledger_backend`. The golden files in ``data/ledger-v1/`` were written by the
ledger before it was split by backend (see :mod:`tests.store.ledger_golden`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from store import ledger
from store.ledger import LedgerError, LedgerRoot, LedgerWriter
from store.ledger_backend import LedgerBackend, record_line
from store.ledger_chain import GENESIS, seal
from store.roots import FsspecRoot, open_root
from tests.store import ledger_golden as golden


@pytest.fixture
def root(store_url: tuple[str, dict[str, str]]) -> Iterator[LedgerRoot]:
    url, env = store_url
    yield Path(url) if not env else open_root(url, json.loads(env["LEGBOTS_STORE_OPTIONS"]))


@pytest.fixture
def backend(root: LedgerRoot) -> LedgerBackend:
    return ledger.backend(root)


def _layout(r: LedgerRoot) -> str:
    return "local" if isinstance(r, Path) else "objects"


def _files_of(r: LedgerRoot, run_id: str) -> dict[str, bytes]:
    """Every file of a run as stored, by its path relative to the run (the lock aside)."""
    if isinstance(r, Path):
        return {k: v for k, v in golden.tree(r / "runs" / run_id).items() if k != "lock"}
    assert isinstance(r, FsspecRoot)
    base = f"{r.base}/runs/{run_id}/"
    return {str(p)[len(base):]: bytes(r.fs.cat_file(p)) for p in sorted(r.fs.find(base))}


def _place_golden(r: LedgerRoot, layout: str) -> dict[str, bytes]:
    files = golden.tree(golden.DATA / layout)
    for rel, data in files.items():
        if isinstance(r, Path):
            (r / "runs" / golden.RUN / rel).parent.mkdir(parents=True, exist_ok=True)
            (r / "runs" / golden.RUN / rel).write_bytes(data)
        else:
            r.write(f"runs/{golden.RUN}/{rel}", data)
    return files


def _golden_records() -> list[dict[str, Any]]:
    """The golden records, parsed here from the local file's lines (the oracle)."""
    data = (golden.DATA / "local" / ledger.LEDGER).read_bytes()
    return [json.loads(line) for line in data.splitlines()]


def test_both_golden_layouts_hold_the_same_records() -> None:
    segments = golden.tree(golden.DATA / "objects")
    joined = b"".join(v for k, v in sorted(segments.items()) if k.startswith("ledger/"))
    assert joined == (golden.DATA / "local" / ledger.LEDGER).read_bytes()
    assert [r["seq"] for r in _golden_records()] == list(range(8))


def test_a_ledger_written_before_the_split_reads_the_same(root: LedgerRoot) -> None:
    _place_golden(root, _layout(root))
    expected = _golden_records()
    assert list(ledger.read(root, golden.RUN).records) == expected
    got = ledger.verify(root, golden.RUN)
    assert got.fault is None and list(got.records) == expected
    assert ledger.load_checkpoint(root, golden.RUN) == golden.STATES[1]
    assert ledger.runs(root) == [golden.RUN] and not ledger.writer_active(root, golden.RUN)
    assert ledger.referenced_addresses(root) == {golden.ROBOT}
    with LedgerWriter(root, golden.RUN) as w:  # a resumed writer continues its chain
        assert w.seq == 8 and list(w.records) == expected
        w.append("note", {"text": "resumed"})
    last = ledger.read(root, golden.RUN).records[-1]
    assert last["seq"] == 8 and last["prev"] == expected[-1]["digest"]


def test_the_writer_lays_a_ledger_out_byte_for_byte_as_before(root: LedgerRoot) -> None:
    golden.write(root)
    assert _files_of(root, golden.RUN) == golden.tree(golden.DATA / _layout(root))


# -- the protocol, on every backend ----------------------------------------------------------

def _lines(n: int, prev: str = GENESIS, first: int = 0) -> list[bytes]:
    """``n`` sealed, chained records from seq ``first`` on, as the lines a sink stores."""
    out = []
    for seq in range(first, first + n):
        rec = seal({"type": "note", "seq": seq, "i": seq}, prev)
        prev = rec["digest"]
        out.append(record_line(rec))
    return out


def test_records_read_back_in_order_from_any_offset_returned(backend: LedgerBackend) -> None:
    lines = _lines(6)
    sink = backend.open_sink("r", repair=False)
    try:
        assert backend.read("r", 0).records == () and backend.verify("r").records == ()
        for seq in range(3):
            sink.record(seq, lines[seq])
        first = backend.read("r", 0)
        sink.compact()
        assert backend.read("r", 0) == first  # compaction changes nothing a reader sees
        for seq in range(3, 6):
            sink.record(seq, lines[seq])
        rest = backend.read("r", first.offset)
    finally:
        sink.close()
    assert [r["i"] for r in first.records] == [0, 1, 2]
    assert [r["i"] for r in rest.records] == [3, 4, 5]
    got = backend.verify("r")
    assert got.fault is None and [record_line(r) for r in got.records] == lines


def test_a_reopened_sink_holds_what_was_written(backend: LedgerBackend) -> None:
    lines = _lines(3)
    sink = backend.open_sink("r", repair=False)
    for seq, line in enumerate(lines):
        sink.record(seq, line)
    sink.close()
    again = backend.open_sink("r", repair=False)
    try:
        assert [record_line(r) for r in again.verified.records] == lines
        assert again.torn_dropped == 0 and again.repaired is None
    finally:
        again.close()


def test_one_sink_holds_a_run_at_a_time(backend: LedgerBackend) -> None:
    assert not backend.writer_active("solo")
    sink = backend.open_sink("solo", repair=False)
    try:
        assert backend.writer_active("solo") and not backend.writer_active("other")
        with pytest.raises(LedgerError, match="another process"):
            backend.open_sink("solo", repair=False)
        other = backend.open_sink("other", repair=False)  # another run is free
        other.close()
    finally:
        sink.close()
    sink.close()  # idempotent
    assert not backend.writer_active("solo")
    backend.open_sink("solo", repair=False).close()


def test_blobs_are_written_whole_replaced_and_dropped(backend: LedgerBackend) -> None:
    sink = backend.open_sink("b", repair=False)
    try:
        with pytest.raises(FileNotFoundError):
            backend.read_blob("b", "state")
        sink.blob("state", b"\x00one")
        assert backend.read_blob("b", "state") == b"\x00one"
        sink.blob("state", b"two" * 1000)
        assert backend.read_blob("b", "state") == b"two" * 1000
        sink.drop_blob("state")
        sink.drop_blob("state")  # dropping a missing blob is no error
        with pytest.raises(FileNotFoundError):
            backend.read_blob("b", "state")
    finally:
        sink.close()


def test_runs_lists_the_ledgers_and_remove_deletes_one(backend: LedgerBackend) -> None:
    assert backend.runs() == []
    for run_id in ("b-run", "a-run"):
        sink = backend.open_sink(run_id, repair=False)
        sink.record(0, _lines(1)[0])
        sink.blob("x", b"x")
        sink.close()
    assert backend.runs() == ["a-run", "b-run"]
    backend.remove("a-run")
    backend.remove("never-written")
    assert backend.runs() == ["b-run"]
    with pytest.raises(LedgerError, match="no ledger"):
        backend.read("a-run", 0)
    with pytest.raises(LedgerError, match="no ledger"):
        backend.verify("a-run")
    with pytest.raises(FileNotFoundError):
        backend.read_blob("a-run", "x")
    assert "a-run" in backend.where("a-run")


METHODS: dict[str, Callable[[LedgerBackend, str], object]] = {
    "where": lambda b, r: b.where(r),
    "read": lambda b, r: b.read(r, 0),
    "verify": lambda b, r: b.verify(r),
    "remove": lambda b, r: b.remove(r),
    "writer_active": lambda b, r: b.writer_active(r),
    "open_sink": lambda b, r: b.open_sink(r, False),
    "read_blob": lambda b, r: b.read_blob(r, "x"),
}


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize("bad", ["../x", "..", "a/b"])
def test_every_method_refuses_a_run_id_that_leaves_runs(backend: LedgerBackend, method: str,
                                                        bad: str) -> None:
    with pytest.raises(LedgerError, match="invalid run id"):
        METHODS[method](backend, bad)
