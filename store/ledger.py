"""Run ledgers: an append-only JSON-lines record of one optimization run.

Each record is one JSON object with ``type`` (``evaluation``, ``generation``,
``checkpoint``, ``run``, ``problem``, ``finished``, ``note`` or any other a caller
appends), a ``seq`` number counting from 0, the record's fields, and the two fields of
its digest chain (:mod:`store.ledger_chain`): ``prev``, the ``digest`` of the record
before it, and ``digest``, the sha256 of its canonical JSON without ``digest``. The
writer seals every record it appends, so the chain is no concern of its callers.
One writer per run; readers may read while the run goes on (:func:`read` with
``offset`` continues where the last read stopped, without verifying); :func:`verify`
walks the chain and names the first record that does not hold.

A writer opening a ledger whose chain does not hold (a record edited, a line of
garbage, a record missing) refuses with :class:`LedgerCorrupt`, naming the file (or
object) and line, unless asked to repair: then the whole ledger is first copied aside
(``ledger.jsonl.corrupt-<n>``, or ``ledger.corrupt-<n>/`` on an object store) and cut
back to the records before the fault, which the writer continues from. A torn last
line is not a fault (see below). Ledgers written before the chain have no digests and
are refused the same way (their first record is the fault).
Every function takes the store root as a local directory (a :class:`~pathlib.Path`)
or a root object of :mod:`store.roots`; the layout depends on the kind of root.

**Local roots** (including POSIX shared filesystems with working ``flock``)::

    runs/<run id>/ledger.jsonl          one record per line
    runs/<run id>/lock                  held (flock) by the single writer
    runs/<run id>/blobs/<name>-<sha>.bin  optimizer checkpoints, named by their content

A record is committed when its terminating newline is on disk (fsynced): readers
ignore a last line without one (a writer killed mid-line), and a writer reopening
the ledger truncates that torn tail before appending, so earlier records are never
touched. The kernel releases the ``flock`` when the writer dies. A checkpoint blob is
named by the first 16 hex digits of its sha256 and written before its record: a crash
in between leaves the previous checkpoint whole; the previous blob is deleted once the
new record is durable. The checkpoint record carries the blob's sha256 (and so does the
chain), so a tampered blob is refused on load (:class:`CheckpointError`).

**Object stores** (S3 and any other fsspec URL) cannot append, so records are
objects, each written whole by one PUT::

    runs/<run id>/ledger/<first seq>-<last seq>.jsonl   (12-digit numbers)
    runs/<run id>/writer.json                           the writer's lease
    runs/<run id>/blobs/<name>-<sha>.bin

Each append writes a one-record object (as durable as a local line); at every
checkpoint the writer merges the one-record objects since the last one into one
segment, then deletes them (a reader that sees both drops the duplicate seqs).
Readers apply the same torn-line rule to every object. The single writer is
enforced by a lease renewed every :data:`LEASE_S` / 4 by a thread: a second writer
is refused while the lease is fresh, unless it names a dead process on the same
host. A writer that finds its lease taken (it was paused beyond the lease, and another
writer started) raises on its next write instead of overwriting the other's records.
S3 has no lock, so two writers starting within the same instant are not excluded;
one coordinator per run is the rule.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from legbots_core.cache import CacheError
from store import address as addr
from store.ledger_chain import (
    SEALS,
    Fault,
    Verified,
    canonical,
    seal,
    verify_file,
    verify_objects,
)
from store.roots import FsspecRoot, LocalRoot

_RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")
_BLOB = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")
_SEGMENT = re.compile(r"([0-9]{12})-([0-9]{12})\.jsonl")
LEDGER = "ledger.jsonl"
LEASE_S = 60.0
"""An object-store writer's lease lasts this long without renewal (s)."""

LedgerRoot = Path | LocalRoot | FsspecRoot
"""Where ledgers live: a local directory, or a store root."""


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


def _check_run_id(run_id: str) -> str:
    if not isinstance(run_id, str) or _RUN_ID.fullmatch(run_id) is None or ".." in run_id:
        raise LedgerError(f"invalid run id {run_id!r}: use letters, digits, '_', '.', '-'")
    return run_id


def _local(root: LedgerRoot) -> Path | None:
    """The local directory of ``root``, None for an object store."""
    if isinstance(root, Path):
        return root
    return root.local


def _objects(root: LedgerRoot) -> FsspecRoot:
    assert isinstance(root, FsspecRoot)
    return root


def run_dir(root: Path, run_id: str) -> Path:
    """``root/runs/<run_id>`` after validating ``run_id`` (local roots).

    Raises:
        LedgerError: a run id that is not a plain name (letters, digits, ``_.-``).
    """
    return root / "runs" / _check_run_id(run_id)


def run_key(run_id: str) -> str:
    """``runs/<run_id>``, the run's prefix in a root, after validating ``run_id``.

    Raises:
        LedgerError: a run id that is not a plain name.
    """
    return f"runs/{_check_run_id(run_id)}"


def describe(root: LedgerRoot, run_id: str) -> str:
    """Where the run's ledger is, for messages."""
    local = _local(root)
    if local is not None:
        return str(run_dir(local, run_id))
    return f"{_objects(root).url}/{run_key(run_id)}"


@dataclass(frozen=True)
class Records:
    """What a read returned.

    Attributes:
        records: the complete records, in order.
        offset: where to continue from (a byte offset in a local ledger, the next
            seq in an object-store one): pass it back to :func:`read`.
        torn: bytes of an incomplete last line that were ignored.
        skipped: complete lines that were not valid JSON objects (reported, not returned).
    """

    records: tuple[dict[str, Any], ...]
    offset: int
    torn: int
    skipped: int


def _parse(data: bytes) -> tuple[list[dict[str, Any]], int, int, int]:
    """(records, bytes consumed, torn bytes, skipped lines) of JSON-lines ``data``."""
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


def _segments(root: FsspecRoot, run_id: str) -> list[tuple[int, int, str]]:
    """(first seq, last seq, key) of every record object of a run, in order."""
    base = f"{run_key(run_id)}/ledger"
    out = []
    for name in root.children(base):
        m = _SEGMENT.fullmatch(name)
        if m is not None:
            out.append((int(m.group(1)), int(m.group(2)), f"{base}/{name}"))
    return sorted(out)


def _read_objects(root: FsspecRoot, run_id: str, offset: int, attempts: int = 5) -> Records:
    return _read_listed(root, run_id, offset, attempts)[0]


def _read_listed(root: FsspecRoot, run_id: str, offset: int, attempts: int = 5
                 ) -> tuple[Records, list[tuple[int, int, str]]]:
    """The records from ``offset`` on and the record objects they were read from."""
    segs = _segments(root, run_id)
    if not segs and not root.exists(f"{run_key(run_id)}/writer.json"):
        raise LedgerError(f"no ledger for run {run_id!r} in {root.url}")
    wanted = [key for _, last, key in segs if last >= offset]
    try:
        files = root.read_many(wanted)
    except FileNotFoundError as e:  # merged away between listing and reading: list again
        if attempts <= 1:
            raise LedgerError(f"run {run_id!r}: ledger objects keep vanishing ({e})") from e
        return _read_listed(root, run_id, offset, attempts - 1)
    by_seq: dict[int, dict[str, Any]] = {}
    torn = skipped = 0
    for key in wanted:
        recs, _, t, k = _parse(files[key])
        torn, skipped = torn + t, skipped + k
        for r in recs:
            seq = r.get("seq")
            if isinstance(seq, int) and seq >= offset:
                by_seq.setdefault(seq, r)
    seqs = sorted(by_seq)
    return Records(tuple(by_seq[q] for q in seqs), seqs[-1] + 1 if seqs else offset, torn,
                   skipped), segs


def read(root: LedgerRoot, run_id: str, offset: int = 0) -> Records:
    """The complete records of a run from ``offset`` on (safe during writes).

    Raises:
        LedgerError: bad run id or no such run.
    """
    local = _local(root)
    if local is None:
        return _read_objects(_objects(root), run_id, offset)
    path = run_dir(local, run_id) / LEDGER
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            data = f.read()
    except FileNotFoundError:
        raise LedgerError(f"no ledger for run {run_id!r} in {local}") from None
    out, end, torn, skipped = _parse(data)
    return Records(tuple(out), offset + end, torn, skipped)


def _object_files(root: FsspecRoot, run_id: str, attempts: int = 5
                  ) -> tuple[list[tuple[int, int, str]], dict[str, bytes]]:
    """Every record object of a run (first, last, key) and its bytes."""
    segs = _segments(root, run_id)
    if not segs and not root.exists(f"{run_key(run_id)}/writer.json"):
        raise LedgerError(f"no ledger for run {run_id!r} in {root.url}")
    try:
        return segs, root.read_many([key for _, _, key in segs])
    except FileNotFoundError as e:  # merged away between listing and reading: list again
        if attempts <= 1:
            raise LedgerError(f"run {run_id!r}: ledger objects keep vanishing ({e})") from e
        return _object_files(root, run_id, attempts - 1)


def _verify_objects(root: FsspecRoot, segs: list[tuple[int, int, str]],
                    files: Mapping[str, bytes]) -> Verified:
    return verify_objects([(first, key, files[key]) for first, _, key in segs],
                          lambda key, n: f"{root.url}/{key} line {n}")


def verify(root: LedgerRoot, run_id: str) -> Verified:
    """Read a whole ledger and check its chain (see :mod:`store.ledger_chain`).

    Returns:
        the records that verify, the first fault (None if the chain holds), torn bytes.

    Raises:
        LedgerError: bad run id or no such run.
    """
    local = _local(root)
    if local is None:
        obj = _objects(root)
        return _verify_objects(obj, *_object_files(obj, run_id))
    path = run_dir(local, run_id) / LEDGER
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LedgerError(f"no ledger for run {run_id!r} in {local}") from None
    return verify_file(data, lambda n: f"{path} line {n}")


def runs(root: LedgerRoot) -> list[str]:
    """The run ids that have a ledger under ``root``."""
    local = _local(root)
    if local is None:
        obj = _objects(root)
        return [n for n in obj.children("runs") if _RUN_ID.fullmatch(n)
                and (obj.children(f"runs/{n}/ledger") or obj.exists(f"runs/{n}/writer.json"))]
    base = local / "runs"
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if (p / LEDGER).is_file())


def exists(root: LedgerRoot, run_id: str) -> bool:
    """Whether the run has a ledger."""
    return _check_run_id(run_id) in runs(root)


def remove(root: LedgerRoot, run_id: str) -> None:
    """Delete a run's ledger and blobs (``submit --restart``); the caller checks it is idle."""
    local = _local(root)
    if local is None:
        _objects(root).remove(run_key(run_id))
        return
    shutil.rmtree(run_dir(local, run_id), ignore_errors=True)


def referenced_addresses(root: LedgerRoot) -> set[str]:
    """Every artifact address named by a record of any run (``robot_address``, ``addresses``)."""
    found: set[str] = set()
    for run_id in runs(root):
        for rec in read(root, run_id).records:
            a = rec.get("robot_address")
            if isinstance(a, str) and addr.is_address(a):
                found.add(a)
            for a in rec.get("addresses", ()) if isinstance(rec.get("addresses"), list) else ():
                if isinstance(a, str) and addr.is_address(a):
                    found.add(a)
    return found


# -- the single writer ------------------------------------------------------------------------

def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _lease(root: FsspecRoot, run_id: str) -> dict[str, Any] | None:
    key = f"{run_key(run_id)}/writer.json"
    try:
        raw = root.read_many([key])[key]
        lease = json.loads(raw)
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return lease if isinstance(lease, dict) else None


def _lease_holder(lease: Mapping[str, Any] | None, now: float) -> str | None:
    """Who holds a lease that is still valid (None if it expired or its process died)."""
    if lease is None or now - float(lease.get("renewed_unix", 0.0)) > LEASE_S:
        return None
    host, pid = lease.get("host"), lease.get("pid")
    if host == socket.gethostname() and isinstance(pid, int) and not _pid_alive(pid):
        return None
    return f"{host}, pid {pid}"


def writer_active(root: LedgerRoot, run_id: str) -> bool:
    """Whether a writer holds the run's ledger now (its lock, or a valid lease)."""
    local = _local(root)
    if local is None:
        return _lease_holder(_lease(_objects(root), run_id), time.time()) is not None
    lock = run_dir(local, run_id) / "lock"
    if not lock.exists():
        return False
    with open(lock, "a+b") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
    return False


class _FileSink:
    """A local ledger file under an exclusive ``flock``."""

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
        self._f.write(line)
        self._f.flush()
        os.fsync(self._f.fileno())

    def blob(self, name: str, data: bytes) -> None:
        blobs = self.dir / "blobs"
        blobs.mkdir(exist_ok=True)
        tmp = blobs / f".{name}.partial"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, blobs / f"{name}.bin")

    def drop_blob(self, name: str) -> None:
        (self.dir / "blobs" / f"{name}.bin").unlink(missing_ok=True)

    def compact(self) -> None:
        """Nothing to do: one file."""

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()


class _ObjectSink:
    """Record objects and a renewed lease on an object store (see the module docstring)."""

    def __init__(self, root: FsspecRoot, run_id: str, repair: bool) -> None:
        self.root, self.run_id, self.base = root, run_id, run_key(run_id)
        holder = _lease_holder(_lease(root, run_id), time.time())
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
            segs, files = _object_files(root, run_id)
            got = _verify_objects(root, segs, files)
            self.torn_dropped = got.torn
            # one-record objects not yet merged (a crash before the checkpoint that merges
            # them), and merged ones a crash left behind: both go into the next merge
            singles = {first for first, last, _ in segs if first == last}
            self._pending: list[tuple[int, bytes]] = [
                (int(r["seq"]), _line(r)) for r in got.records if r["seq"] in singles]
            if got.fault is not None:
                if not repair:
                    raise LedgerCorrupt(run_id, got.fault)
                self.repaired = got.fault, self._cut(segs, files, got)
            self.verified = got  # what the ledger held when the writer opened
        except BaseException:
            self.close()
            raise

    def _cut(self, segs: list[tuple[int, int, str]], files: Mapping[str, bytes],
             got: Verified) -> str:
        """Copy every record object to ``ledger.corrupt-<n>/``, keep only ``got.records``."""
        taken = [int(m.group(1)) for name in self.root.children(self.base)
                 if (m := re.fullmatch(r"ledger\.corrupt-([0-9]+)", name))]
        aside = f"{self.base}/ledger.corrupt-{max(taken, default=0) + 1}"
        for _, _, key in segs:
            self.root.write(f"{aside}/{key.rsplit('/', 1)[1]}", files[key])
        keep = None
        if got.records:  # the good records as one segment, written before the rest goes
            keep = f"{self.base}/ledger/{0:012d}-{len(got.records) - 1:012d}.jsonl"
            self.root.write(keep, b"".join(_line(r) for r in got.records))
        for _, _, key in segs:
            if key != keep:
                self.root.remove(key)
        self._pending = []
        return f"{self.root.url}/{aside}"

    def _renew(self) -> None:
        """Renew the lease, unless another writer took it (then this writer is done)."""
        if self._renewed_at > -math.inf:
            lease = _lease(self.root, self.run_id)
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
        self._guard()
        self.root.write(f"{self.base}/ledger/{seq:012d}-{seq:012d}.jsonl", line)
        self._pending.append((seq, line))

    def blob(self, name: str, data: bytes) -> None:
        self._guard()
        self.root.write(f"{self.base}/blobs/{name}.bin", data)

    def drop_blob(self, name: str) -> None:
        self.root.remove(f"{self.base}/blobs/{name}.bin")

    def compact(self) -> None:
        """Merge the one-record objects since the last merge into one segment."""
        if len(self._pending) < 2 or self._lost:
            return
        self._guard()
        self._pending.sort()
        first, last = self._pending[0][0], self._pending[-1][0]
        self.root.write(f"{self.base}/ledger/{first:012d}-{last:012d}.jsonl",
                        b"".join(line for _, line in self._pending))
        for seq, _ in self._pending:
            self.root.remove(f"{self.base}/ledger/{seq:012d}-{seq:012d}.jsonl")
        self._pending = []

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        lease = _lease(self.root, self.run_id)
        if not self._lost and lease is not None and lease.get("token") == self._token:
            self.root.remove(f"{self.base}/writer.json")


def _blob_file(name: str, sha256: str) -> str:
    """The file (without ``.bin``) of checkpoint ``name`` with content ``sha256``."""
    if not re.fullmatch(r"[0-9a-f]{64}", sha256):
        raise LedgerError(f"bad checkpoint digest {sha256!r} in the ledger")
    return f"{name}-{sha256[:16]}"


def _line(rec: Mapping[str, Any]) -> bytes:
    return canonical(rec) + b"\n"


class LedgerWriter:
    """The single writer of one run's ledger (use as a context manager).

    Args:
        root: the store root (a local directory or an object store).
        run_id: the run's name (letters, digits, ``_.-``).
        repair: if the ledger's chain does not hold, copy the ledger aside and cut it back
            to the records before the fault (else refuse).

    Attributes:
        seq: the seq of the next record.
        torn_dropped: bytes of a torn last record found (and dropped) on opening.
        records: the (verified) records the ledger held when the writer opened.
        repaired: (the fault, where the copy of the ledger went) if it was repaired.

    Raises:
        LedgerCorrupt: the chain does not hold and ``repair`` is false.
        LedgerError: bad run id, or another process is writing this run.
    """

    def __init__(self, root: LedgerRoot, run_id: str, *, repair: bool = False) -> None:
        local = _local(root)
        self._sink: _FileSink | _ObjectSink = (
            _FileSink(local, run_id, repair) if local is not None
            else _ObjectSink(_objects(root), run_id, repair))
        got = self._sink.verified
        self.records = got.records
        self.seq = len(self.records)
        self._prev = got.head
        self.torn_dropped = self._sink.torn_dropped
        self.repaired = self._sink.repaired
        self.run_id = run_id
        self._blobs = {str(r["name"]): str(r["sha256"])  # checkpoint -> its latest blob's sha
                       for r in self.records if r.get("type") == "checkpoint"}

    def __enter__(self) -> LedgerWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Flush, merge pending record objects and release the lock or lease."""
        try:
            self._sink.compact()
        finally:
            self._sink.close()

    def append(self, type_: str, fields: Mapping[str, Any]) -> int:
        """Append one record (durable when this returns); returns its ``seq``.

        Raises:
            LedgerError: fields that are not JSON-able (NaN and infinities become null), or
                that the writer sets itself (``type``, ``seq``, ``prev``, ``digest``).
        """
        sealed = sorted(set(fields) & set(SEALS))
        if sealed:
            raise LedgerError(f"a record cannot set {sealed}: the ledger writer sets them")
        rec = seal({"type": type_, "seq": self.seq, **_jsonable(dict(fields))}, self._prev)
        self._sink.record(self.seq, _line(rec))
        self._prev = rec["digest"]
        self.seq += 1
        return int(rec["seq"])

    def evaluation(self, *, candidate_id: str, params: Mapping[str, float],
                   scores: Mapping[str, float], status: str, timings_s: Mapping[str, float],
                   robot_address: str | None, seed: int, code_version: str,
                   generation: int | None = None) -> int:
        """Record one evaluation (``robot_address`` keeps the robot alive through ``gc``)."""
        if robot_address is not None:
            addr.validate(robot_address)
        return self.append("evaluation", {
            "candidate_id": candidate_id, "generation": generation, "params": dict(params),
            "scores": dict(scores), "status": status, "timings_s": dict(timings_s),
            "robot_address": robot_address, "seed": seed, "code_version": code_version})

    def generation(self, generation: int, stats: Mapping[str, Any]) -> int:
        """Record the statistics of one generation."""
        return self.append("generation", {"generation": generation, "stats": dict(stats)})

    def checkpoint(self, name: str, data: bytes) -> int:
        """Write blob ``name`` atomically, then record it with its sha256.

        Raises:
            LedgerError: a name that is not a plain word.
        """
        if _BLOB.fullmatch(name) is None or ".." in name:
            raise LedgerError(f"invalid checkpoint name {name!r}")
        sha = hashlib.sha256(data).hexdigest()
        # The blob is named by its content, so a crash between writing it and recording it
        # leaves the previous checkpoint (and its blob) intact; the previous blob goes once
        # the new record is durable.
        self._sink.blob(_blob_file(name, sha), data)
        seq = self.append("checkpoint", {"name": name, "size": len(data), "sha256": sha})
        previous = self._blobs.get(name)
        if previous is not None and previous != sha:
            self._sink.drop_blob(_blob_file(name, previous))
        self._blobs[name] = sha
        self._sink.compact()
        return seq


def load_checkpoint(root: LedgerRoot, run_id: str, name: str | None = None,
                    records: tuple[dict[str, Any], ...] | None = None) -> bytes | None:
    """The latest (or the named) recorded checkpoint, verified; None if there is none.

    Args:
        root: the store root.
        run_id: the run.
        name: the checkpoint's name (None: the latest of any name).
        records: the run's records if already read (e.g. verified); else they are read.

    Raises:
        CheckpointError: the blob is missing or its sha256 differs from the record.
        LedgerError: a bad checkpoint name in the ledger.
    """
    recs = [r for r in (read(root, run_id).records if records is None else records)
            if r.get("type") == "checkpoint" and (name is None or r.get("name") == name)]
    if not recs:
        return None
    rec = recs[-1]
    if _BLOB.fullmatch(str(rec["name"])) is None or ".." in str(rec["name"]):
        raise LedgerError(f"run {run_id!r}: bad checkpoint name {rec['name']!r} in the ledger")
    local = _local(root)
    data = None
    for file in (_blob_file(str(rec["name"]), str(rec["sha256"])), str(rec["name"])):
        try:  # content-named, else the name alone (ledgers written before)
            if local is None:
                key = f"{run_key(run_id)}/blobs/{file}.bin"
                data = _objects(root).read_many([key])[key]
            else:
                data = (run_dir(local, run_id) / "blobs" / f"{file}.bin").read_bytes()
            break
        except FileNotFoundError:
            continue
    if data is None:
        raise CheckpointError(f"run {run_id!r}: checkpoint {rec['name']!r} is missing")
    if hashlib.sha256(data).hexdigest() != rec["sha256"]:
        raise CheckpointError(f"run {run_id!r}: checkpoint {rec['name']!r} is corrupt "
                              "(its sha256 differs from the ledger's)")
    return data


def _jsonable(value: Any) -> Any:
    """JSON-native ``value``: numpy scalars/arrays unwrapped, tuples as lists, NaN/inf as None.

    Raises:
        LedgerError: a value of another type.
    """
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return _jsonable(tolist())
    raise LedgerError(f"cannot record a value of type {type(value).__name__}")
