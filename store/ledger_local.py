"""Run ledgers in a local directory: one file per run, appended under an exclusive ``flock``.

Layout (also on POSIX shared filesystems with working ``flock``)::

    runs/<run id>/ledger.jsonl          one record per line
    runs/<run id>/lock                  held (flock) by the single writer
    runs/<run id>/blobs/<name>-<sha>.bin  optimizer checkpoints, named by their content

A record is committed when its terminating newline is on disk (fsynced): readers
ignore a last line without one (a writer killed mid-line), and a writer reopening the
ledger truncates that torn tail before appending, so earlier records are never touched.
The kernel releases the ``flock`` when the writer dies. A repair copies the whole file
to ``ledger.jsonl.corrupt-<n>`` (the first free n) and truncates the ledger at the fault.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path
from typing import BinaryIO

from store.ledger_backend import LedgerCorrupt, LedgerError, Records, parse_lines, run_key
from store.ledger_chain import Fault, Verified, verify_file

LEDGER = "ledger.jsonl"
"""The file of a run's records, in its run directory."""


def run_dir(root: Path, run_id: str) -> Path:
    """``root/runs/<run_id>`` after validating ``run_id``.

    Raises:
        LedgerError: a run id that is not a plain name (letters, digits, ``_.-``).
    """
    return root / run_key(run_id)


class LocalLedger:
    """The ledgers under a local directory (see the module docstring).

    Args:
        root: the store root directory.
    """

    def __init__(self, root: Path) -> None:
        self.root = root

    def where(self, run_id: str) -> str:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return str(run_dir(self.root, run_id))

    def _data(self, run_id: str, offset: int = 0) -> tuple[Path, bytes]:
        path = run_dir(self.root, run_id) / LEDGER
        try:
            with open(path, "rb") as f:
                f.seek(offset)
                return path, f.read()
        except FileNotFoundError:
            raise LedgerError(f"no ledger for run {run_id!r} in {self.root}") from None

    def read(self, run_id: str, offset: int) -> Records:
        """See :class:`store.ledger_backend.LedgerBackend` (``offset`` is in bytes)."""
        _, data = self._data(run_id, offset)
        out, end, torn, skipped = parse_lines(data)
        return Records(tuple(out), offset + end, torn, skipped)

    def verify(self, run_id: str) -> Verified:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        path, data = self._data(run_id)
        return verify_file(data, lambda n: f"{path} line {n}")

    def runs(self) -> list[str]:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        base = self.root / "runs"
        if not base.is_dir():
            return []
        return sorted(p.name for p in base.iterdir() if (p / LEDGER).is_file())

    def remove(self, run_id: str) -> None:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        shutil.rmtree(run_dir(self.root, run_id), ignore_errors=True)

    def writer_active(self, run_id: str) -> bool:
        """See :class:`store.ledger_backend.LedgerBackend` (whether the lock is held)."""
        lock = run_dir(self.root, run_id) / "lock"
        if not lock.exists():
            return False
        with open(lock, "a+b") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
        return False

    def open_sink(self, run_id: str, repair: bool) -> FileSink:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return FileSink(self.root, run_id, repair)

    def read_blob(self, run_id: str, name: str) -> bytes:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return (run_dir(self.root, run_id) / "blobs" / f"{name}.bin").read_bytes()


class FileSink:
    """A local ledger file under an exclusive ``flock`` (a
    :class:`store.ledger_backend.LedgerSink`)."""

    def __init__(self, root: Path, run_id: str, repair: bool) -> None:
        self.dir = run_dir(root, run_id)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.dir / "lock", "a+b")  # held for the writer's life
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise LedgerError(f"run {run_id!r} is being written by another process") from None
        self._f: BinaryIO = open(self.dir / LEDGER, "a+b")
        self._f.seek(0)
        data = self._f.read()
        path = self.dir / LEDGER
        got = verify_file(data, lambda n: f"{path} line {n}")
        self.repaired: tuple[Fault, str] | None = None
        keep = len(data) - got.torn  # a torn last line from a crash: drop it, keep the rest
        if got.fault is not None:
            if not repair:
                self.close()
                raise LedgerCorrupt(run_id, got.fault)
            assert got.fault.offset is not None
            self.repaired = got.fault, self._set_aside(data)
            keep = got.fault.offset
        if keep < len(data):
            self._f.truncate(keep)
            os.fsync(self._f.fileno())
        self.torn_dropped = got.torn
        self.verified = got  # what the ledger held when the writer opened

    def _set_aside(self, data: bytes) -> str:
        """Copy the whole ledger to ``ledger.jsonl.corrupt-<n>`` (the first free n)."""
        n = 1
        while (self.dir / f"{LEDGER}.corrupt-{n}").exists():
            n += 1
        aside = self.dir / f"{LEDGER}.corrupt-{n}"
        with open(aside, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        return str(aside)

    def record(self, seq: int, line: bytes) -> None:
        """See :class:`store.ledger_backend.LedgerSink` (one fsynced line)."""
        self._f.write(line)
        self._f.flush()
        os.fsync(self._f.fileno())

    def blob(self, name: str, data: bytes) -> None:
        """See :class:`store.ledger_backend.LedgerSink` (temp file, fsync, rename)."""
        blobs = self.dir / "blobs"
        blobs.mkdir(exist_ok=True)
        tmp = blobs / f".{name}.partial"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, blobs / f"{name}.bin")

    def drop_blob(self, name: str) -> None:
        """See :class:`store.ledger_backend.LedgerSink`."""
        (self.dir / "blobs" / f"{name}.bin").unlink(missing_ok=True)

    def compact(self) -> None:
        """Nothing to do: one file."""

    def close(self) -> None:
        """See :class:`store.ledger_backend.LedgerSink` (closes the file, unlocks)."""
        if not self._f.closed:
            self._f.close()
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
