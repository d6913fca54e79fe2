"""Run ledgers on an object store (S3, any fsspec URL): record objects and a lease.

An object store cannot append, so records are objects, each written whole by one PUT::

    runs/<run id>/ledger/<first seq>-<last seq>.jsonl   (12-digit numbers)
    runs/<run id>/writer.json                           the writer's lease
    runs/<run id>/blobs/<name>-<sha>.bin

Each append writes a one-record object (as durable as a local line); at every
checkpoint the writer merges the one-record objects since the last one into one
segment, then deletes them (a reader that sees both drops the duplicate seqs). Readers
apply the torn-line rule to every object. The single writer is enforced by a lease
renewed every :data:`LEASE_S` / 4 by a thread: a second writer is refused while the
lease is fresh, unless it names a dead process on the same host. A writer that finds its
lease taken (it was paused beyond the lease, and another writer started) raises on its
next write instead of overwriting the other's records. S3 has no lock, so two writers
starting within the same instant are not excluded; one coordinator per run is the rule.
A repair copies every record object to ``ledger.corrupt-<n>/`` and keeps the good
records as one segment.
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import socket
import threading
import time
from collections.abc import Mapping
from typing import Any

from store.ledger_backend import (
    RUN_ID,
    LedgerCorrupt,
    LedgerError,
    Records,
    parse_lines,
    record_line,
    run_key,
)
from store.ledger_chain import Fault, Verified, verify_objects
from store.roots import FsspecRoot

LEASE_S = 60.0
"""An object-store writer's lease lasts this long without renewal (s)."""

_SEGMENT = re.compile(r"([0-9]{12})-([0-9]{12})\.jsonl")

Segments = list[tuple[int, int, str]]
"""(first seq, last seq, key) of record objects, in order."""


def _segment_key(run_id: str, first: int, last: int) -> str:
    return f"{run_key(run_id)}/ledger/{first:012d}-{last:012d}.jsonl"


class ObjectLedger:
    """The ledgers under an object-store root (see the module docstring).

    Args:
        root: the store root.
    """

    def __init__(self, root: FsspecRoot) -> None:
        self.root = root

    def where(self, run_id: str) -> str:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return f"{self.root.url}/{run_key(run_id)}"

    def segments(self, run_id: str) -> Segments:
        """Every record object of a run, in order."""
        base = f"{run_key(run_id)}/ledger"
        out = []
        for name in self.root.children(base):
            m = _SEGMENT.fullmatch(name)
            if m is not None:
                out.append((int(m.group(1)), int(m.group(2)), f"{base}/{name}"))
        return sorted(out)

    def objects(self, run_id: str, offset: int = 0, attempts: int = 5
                ) -> tuple[Segments, dict[str, bytes]]:
        """Every record object of a run, and the bytes of those holding seqs from ``offset``.

        Raises:
            LedgerError: no such run, or its objects keep being merged away while read.
        """
        segs = self.segments(run_id)
        if not segs and not self.root.exists(f"{run_key(run_id)}/writer.json"):
            raise LedgerError(f"no ledger for run {run_id!r} in {self.root.url}")
        try:
            return segs, self.root.read_many([key for _, last, key in segs if last >= offset])
        except FileNotFoundError as e:  # merged away between listing and reading: list again
            if attempts <= 1:
                raise LedgerError(f"run {run_id!r}: ledger objects keep vanishing ({e})") from e
            return self.objects(run_id, offset, attempts - 1)

    def read(self, run_id: str, offset: int) -> Records:
        """See :class:`store.ledger_backend.LedgerBackend` (``offset`` is the next seq)."""
        _, files = self.objects(run_id, offset)
        by_seq: dict[int, dict[str, Any]] = {}
        torn = skipped = 0
        for data in files.values():
            recs, _, t, k = parse_lines(data)
            torn, skipped = torn + t, skipped + k
            for r in recs:
                seq = r.get("seq")
                if isinstance(seq, int) and seq >= offset:
                    by_seq.setdefault(seq, r)
        seqs = sorted(by_seq)
        return Records(tuple(by_seq[q] for q in seqs), seqs[-1] + 1 if seqs else offset, torn,
                       skipped)

    def verify_objects(self, segs: Segments, files: Mapping[str, bytes]) -> Verified:
        """The chain of the record objects ``segs`` whose bytes are ``files``."""
        return verify_objects([(first, key, files[key]) for first, _, key in segs],
                              lambda key, n: f"{self.root.url}/{key} line {n}")

    def verify(self, run_id: str) -> Verified:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return self.verify_objects(*self.objects(run_id))

    def runs(self) -> list[str]:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return [n for n in self.root.children("runs") if RUN_ID.fullmatch(n)
                and (self.root.children(f"runs/{n}/ledger")
                     or self.root.exists(f"runs/{n}/writer.json"))]

    def remove(self, run_id: str) -> None:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        self.root.remove(run_key(run_id))

    def lease(self, run_id: str) -> dict[str, Any] | None:
        """The run's lease as written (None if there is none or it is unreadable)."""
        key = f"{run_key(run_id)}/writer.json"
        try:
            lease = json.loads(self.root.read_many([key])[key])
        except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
            return None
        return lease if isinstance(lease, dict) else None

    def writer_active(self, run_id: str) -> bool:
        """See :class:`store.ledger_backend.LedgerBackend` (whether the lease is valid)."""
        return _lease_holder(self.lease(run_id), time.time()) is not None

    def open_sink(self, run_id: str, repair: bool) -> ObjectSink:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        return ObjectSink(self, run_id, repair)

    def read_blob(self, run_id: str, name: str) -> bytes:
        """See :class:`store.ledger_backend.LedgerBackend`."""
        key = f"{run_key(run_id)}/blobs/{name}.bin"
        return self.root.read_many([key])[key]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _lease_holder(lease: Mapping[str, Any] | None, now: float) -> str | None:
    """Who holds a lease that is still valid (None if it expired or its process died)."""
    if lease is None or now - float(lease.get("renewed_unix", 0.0)) > LEASE_S:
        return None
    host, pid = lease.get("host"), lease.get("pid")
    if host == socket.gethostname() and isinstance(pid, int) and not _pid_alive(pid):
        return None
    return f"{host}, pid {pid}"


class ObjectSink:
    """Record objects and a renewed lease (a :class:`store.ledger_backend.LedgerSink`)."""

    def __init__(self, ledgers: ObjectLedger, run_id: str, repair: bool) -> None:
        self.ledgers, self.root = ledgers, ledgers.root
        self.run_id, self.base = run_id, run_key(run_id)
        holder = _lease_holder(ledgers.lease(run_id), time.time())
        if holder is not None:
            raise LedgerError(f"run {run_id!r} is being written by another process ({holder})")
        self._token = secrets.token_hex(8)
        self._lost = False
        self._renewed_at = -math.inf
        self._renew()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._keep_lease, daemon=True,
                                        name=f"ledger-lease-{run_id}")
        self._thread.start()
        self.repaired: tuple[Fault, str] | None = None
        try:
            segs, files = ledgers.objects(run_id)
            got = ledgers.verify_objects(segs, files)
            self.torn_dropped = got.torn
            # one-record objects not yet merged (a crash before the checkpoint that merges
            # them), and merged ones a crash left behind: both go into the next merge
            singles = {first for first, last, _ in segs if first == last}
            self._pending: list[tuple[int, bytes]] = [
                (int(r["seq"]), record_line(r)) for r in got.records if r["seq"] in singles]
            if got.fault is not None:
                if not repair:
                    raise LedgerCorrupt(run_id, got.fault)
                self.repaired = got.fault, self._cut(segs, files, got)
            self.verified = got  # what the ledger held when the writer opened
        except BaseException:
            self.close()
            raise

    def _cut(self, segs: Segments, files: Mapping[str, bytes], got: Verified) -> str:
        """Copy every record object to ``ledger.corrupt-<n>/``, keep only ``got.records``."""
        taken = [int(m.group(1)) for name in self.root.children(self.base)
                 if (m := re.fullmatch(r"ledger\.corrupt-([0-9]+)", name))]
        aside = f"{self.base}/ledger.corrupt-{max(taken, default=0) + 1}"
        for _, _, key in segs:
            self.root.write(f"{aside}/{key.rsplit('/', 1)[1]}", files[key])
        keep = None
        if got.records:  # the good records as one segment, written before the rest goes
            keep = _segment_key(self.run_id, 0, len(got.records) - 1)
            self.root.write(keep, b"".join(record_line(r) for r in got.records))
        for _, _, key in segs:
            if key != keep:
                self.root.remove(key)
        self._pending = []
        return f"{self.root.url}/{aside}"

    def _renew(self) -> None:
        """Renew the lease, unless another writer took it (then this writer is done)."""
        if self._renewed_at > -math.inf:
            lease = self.ledgers.lease(self.run_id)
            if lease is None or lease.get("token") != self._token:
                self._lost = True  # expired while we were paused, and taken (or removed)
                return
        now = time.time()
        lease = {"token": self._token, "host": socket.gethostname(), "pid": os.getpid(),
                 "renewed_unix": now}
        self.root.write(f"{self.base}/writer.json", json.dumps(lease).encode())
        self._renewed_at = now

    def _keep_lease(self) -> None:
        while not self._stop.wait(LEASE_S / 4) and not self._lost:
            try:
                self._renew()
            except Exception:  # the next renewal tries again; writes check the lease age
                pass

    def _guard(self) -> None:
        """Refuse to write without a lease this writer knows it still holds.

        Raises:
            LedgerError: the lease was lost (another writer took it after this one was
                paused beyond :data:`LEASE_S`), or cannot be renewed in time.
        """
        if not self._lost and time.time() - self._renewed_at > LEASE_S / 2:
            self._renew()
        if self._lost:
            raise LedgerError(f"run {self.run_id!r}: this writer lost its lease to another "
                              "process; it stops writing")

    def record(self, seq: int, line: bytes) -> None:
        """See :class:`store.ledger_backend.LedgerSink` (a one-record object)."""
        self._guard()
        self.root.write(_segment_key(self.run_id, seq, seq), line)
        self._pending.append((seq, line))

    def blob(self, name: str, data: bytes) -> None:
        """See :class:`store.ledger_backend.LedgerSink` (one PUT)."""
        self._guard()
        self.root.write(f"{self.base}/blobs/{name}.bin", data)

    def drop_blob(self, name: str) -> None:
        """See :class:`store.ledger_backend.LedgerSink`."""
        self.root.remove(f"{self.base}/blobs/{name}.bin")

    def compact(self) -> None:
        """Merge the one-record objects since the last merge into one segment."""
        if len(self._pending) < 2 or self._lost:
            return
        self._guard()
        self._pending.sort()
        first, last = self._pending[0][0], self._pending[-1][0]
        self.root.write(_segment_key(self.run_id, first, last),
                        b"".join(line for _, line in self._pending))
        for seq, _ in self._pending:
            self.root.remove(_segment_key(self.run_id, seq, seq))
        self._pending = []

    def close(self) -> None:
        """See :class:`store.ledger_backend.LedgerSink` (stops renewing, drops the lease)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        lease = self.ledgers.lease(self.run_id)
        if not self._lost and lease is not None and lease.get("token") == self._token:
            self.root.remove(f"{self.base}/writer.json")
