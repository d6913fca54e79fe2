"""What a run ledger needs from where it is kept: one protocol, one implementation per root.

:mod:`store.ledger` writes the ledger logic once (records sealed into a chain, the single
writer, checkpoints named by their content) over :class:`LedgerBackend`, which keeps the
records of the runs of one store root, and :class:`LedgerSink`, one writer's hold on one
run. Two backends implement them, each with its own layout (kept as it was, so ledgers
written before read the same):

- :class:`store.ledger_local.LocalLedger`: a local directory (or a POSIX shared
  filesystem with working ``flock``): one ``ledger.jsonl`` per run, appended and fsynced.
- :class:`store.ledger_objects.ObjectLedger`: an object store (S3, any fsspec URL), which
  cannot append: one object per record, merged into segments, and a lease.

Both keep a run under ``runs/<run id>/``. This module also holds what both share: the
errors, the run id rule, :class:`Records` and the torn-line rule of :func:`parse_lines`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from legbots_core.cache import CacheError
from store.ledger_chain import Fault, Verified, canonical

RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")
"""A run id: a plain name, so that it cannot leave ``runs/``."""


class LedgerError(CacheError):
    """A ledger that cannot be opened or written (bad run id, second writer)."""


class LedgerCorrupt(LedgerError):
    """A ledger whose digest chain does not hold (one line: where, which record, what).

    Attributes:
        fault: the first record that does not verify.
    """

    def __init__(self, run_id: str, fault: Fault) -> None:
        super().__init__(f"run {run_id!r}: ledger {fault}")
        self.fault = fault


class CheckpointError(LedgerError):
    """A recorded checkpoint whose blob is missing or differs from its sha256."""


def check_run_id(run_id: str) -> str:
    """``run_id`` if it is a plain name (letters, digits, ``_.-``).

    Raises:
        LedgerError: it is not.
    """
    if not isinstance(run_id, str) or RUN_ID.fullmatch(run_id) is None or ".." in run_id:
        raise LedgerError(f"invalid run id {run_id!r}: use letters, digits, '_', '.', '-'")
    return run_id


def run_key(run_id: str) -> str:
    """``runs/<run_id>``, the run's prefix in a root, after validating ``run_id``.

    Raises:
        LedgerError: a run id that is not a plain name.
    """
    return f"runs/{check_run_id(run_id)}"


@dataclass(frozen=True)
class Records:
    """What a read returned.

    Attributes:
        records: the complete records, in order.
        offset: where to continue from (a byte offset in a local ledger, the next
            seq in an object-store one): pass it back to :func:`store.ledger.read`.
        torn: bytes of an incomplete last line that were ignored.
        skipped: complete lines that were not valid JSON objects (reported, not returned).
    """

    records: tuple[dict[str, Any], ...]
    offset: int
    torn: int
    skipped: int


def parse_lines(data: bytes) -> tuple[list[dict[str, Any]], int, int, int]:
    """(records, bytes consumed, torn bytes, skipped lines) of JSON-lines ``data``.

    A last line without its newline is torn (a writer killed mid-line): not consumed,
    not returned.
    """
    end = data.rfind(b"\n") + 1
    out: list[dict[str, Any]] = []
    skipped = 0
    for line in data[:end].splitlines():
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            skipped += 1
            continue
        if isinstance(rec, dict):
            out.append(rec)
        else:
            skipped += 1
    return out, end, len(data) - end, skipped


def record_line(rec: Mapping[str, Any]) -> bytes:
    """The line that stores a sealed record: its canonical JSON and a newline."""
    return canonical(rec) + b"\n"


class LedgerSink(Protocol):
    """One writer's exclusive hold on one run's ledger, opened by
    :meth:`LedgerBackend.open_sink` (released by :meth:`close`).

    Attributes:
        verified: what the ledger held when the sink opened (after a repair: the records
            before the fault).
        torn_dropped: bytes of a torn last record found on opening (dropped).
        repaired: (the fault, where the copy of the whole ledger went) if it was repaired.
    """

    verified: Verified
    torn_dropped: int
    repaired: tuple[Fault, str] | None

    def record(self, seq: int, line: bytes) -> None:
        """Store record ``seq`` (its canonical JSON and newline): durable when this returns.

        Raises:
            LedgerError: this sink no longer holds the run (it lost its lease).
        """
        ...

    def blob(self, name: str, data: bytes) -> None:
        """Write ``blobs/<name>.bin`` whole or not at all (replacing it)."""
        ...

    def drop_blob(self, name: str) -> None:
        """Delete ``blobs/<name>.bin`` if it exists."""
        ...

    def compact(self) -> None:
        """Merge what was stored since the last compaction (a no-op where nothing is to
        merge); a read sees the same records before and after."""
        ...

    def close(self) -> None:
        """Release the run (idempotent)."""
        ...


class LedgerBackend(Protocol):
    """The run ledgers of one store root (every method validates the run id first)."""

    def where(self, run_id: str) -> str:
        """Where the run's ledger is, for messages."""
        ...

    def read(self, run_id: str, offset: int) -> Records:
        """The complete records from ``offset`` on (0, or a :attr:`Records.offset` this
        backend returned), without verifying; safe while a writer appends.

        Raises:
            LedgerError: no such run.
        """
        ...

    def verify(self, run_id: str) -> Verified:
        """The whole ledger, its chain walked (see :mod:`store.ledger_chain`).

        Raises:
            LedgerError: no such run.
        """
        ...

    def runs(self) -> list[str]:
        """The run ids that have a ledger, sorted."""
        ...

    def remove(self, run_id: str) -> None:
        """Delete the run's ledger and blobs (nothing if there is none)."""
        ...

    def writer_active(self, run_id: str) -> bool:
        """Whether a sink holds the run now (in this process or another)."""
        ...

    def open_sink(self, run_id: str, repair: bool) -> LedgerSink:
        """Hold the run for writing (creating its ledger), after verifying it.

        Args:
            run_id: the run.
            repair: if the chain does not hold, copy the whole ledger aside and cut it
                back to the records before the fault (else refuse).

        Raises:
            LedgerCorrupt: the chain does not hold and ``repair`` is false.
            LedgerError: another writer holds the run.
        """
        ...

    def read_blob(self, run_id: str, name: str) -> bytes:
        """The bytes of ``blobs/<name>.bin``.

        Raises:
            FileNotFoundError: there is no such blob.
        """
        ...
