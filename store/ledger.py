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
and cut back to the records before the fault, which the writer continues from. A torn
last line (one without its newline: a writer killed mid-line) is not a fault: readers
ignore it and the next writer drops it. Ledgers written before the chain have no
digests and are refused the same way (their first record is the fault). Checkpoints
are blobs named by the first 16 hex digits of their sha256 and written before their
record: a crash in between leaves the previous checkpoint whole; the previous blob is
deleted once the new record is durable. The checkpoint record carries the blob's sha256
(and so does the chain), so a tampered blob is refused on load (:class:`CheckpointError`).

Every function takes the store root as a local directory (a :class:`~pathlib.Path`)
or a root object of :mod:`store.roots`. This module is the ledger's logic, written
once; where the records are kept is a :class:`~store.ledger_backend.LedgerBackend`
chosen by the kind of root (:func:`backend`), each with its own layout: one fsynced
file under ``flock`` on a local root (:mod:`store.ledger_local`), one object per record
and a lease on an object store (:mod:`store.ledger_objects`).
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from store import address as addr
from store.ledger_backend import (
    CheckpointError,
    LedgerBackend,
    LedgerCorrupt,
    LedgerError,
    Records,
    check_run_id,
    record_line,
    run_key,
)
from store.ledger_chain import SEALS, Verified, seal
from store.ledger_local import LEDGER, LocalLedger, run_dir
from store.ledger_objects import ObjectLedger
from store.roots import FsspecRoot, LocalRoot

__all__ = [
    "LEDGER", "CheckpointError", "LedgerCorrupt", "LedgerError", "LedgerRoot", "LedgerWriter",
    "Records", "backend", "describe", "exists", "load_checkpoint", "read",
    "referenced_addresses", "remove", "run_dir", "run_key", "runs", "verify", "writer_active",
]

_BLOB = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")

LedgerRoot = Path | LocalRoot | FsspecRoot
"""Where ledgers live: a local directory, or a store root."""


def backend(root: LedgerRoot) -> LedgerBackend:
    """Where ``root`` keeps its ledgers: a local directory, or an object store."""
    if isinstance(root, Path):
        return LocalLedger(root)
    if root.local is not None:
        return LocalLedger(root.local)
    assert isinstance(root, FsspecRoot)
    return ObjectLedger(root)


def describe(root: LedgerRoot, run_id: str) -> str:
    """Where the run's ledger is, for messages."""
    return backend(root).where(run_id)


def read(root: LedgerRoot, run_id: str, offset: int = 0) -> Records:
    """The complete records of a run from ``offset`` on (safe during writes).

    Raises:
        LedgerError: bad run id or no such run.
    """
    return backend(root).read(run_id, offset)


def verify(root: LedgerRoot, run_id: str) -> Verified:
    """Read a whole ledger and check its chain (see :mod:`store.ledger_chain`).

    Returns:
        the records that verify, the first fault (None if the chain holds), torn bytes.

    Raises:
        LedgerError: bad run id or no such run.
    """
    return backend(root).verify(run_id)


def runs(root: LedgerRoot) -> list[str]:
    """The run ids that have a ledger under ``root``."""
    return backend(root).runs()


def exists(root: LedgerRoot, run_id: str) -> bool:
    """Whether the run has a ledger."""
    return check_run_id(run_id) in runs(root)


def remove(root: LedgerRoot, run_id: str) -> None:
    """Delete a run's ledger and blobs (``submit --restart``); the caller checks it is idle."""
    backend(root).remove(run_id)


def writer_active(root: LedgerRoot, run_id: str) -> bool:
    """Whether a writer holds the run's ledger now (its lock, or a valid lease)."""
    return backend(root).writer_active(run_id)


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


def _blob_file(name: str, sha256: str) -> str:
    """The file (without ``.bin``) of checkpoint ``name`` with content ``sha256``."""
    if not re.fullmatch(r"[0-9a-f]{64}", sha256):
        raise LedgerError(f"bad checkpoint digest {sha256!r} in the ledger")
    return f"{name}-{sha256[:16]}"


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
        self._sink = backend(root).open_sink(run_id, repair)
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
        self._sink.record(self.seq, record_line(rec))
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
    ledgers = backend(root)
    data = None
    for file in (_blob_file(str(rec["name"]), str(rec["sha256"])), str(rec["name"])):
        try:  # content-named, else the name alone (ledgers written before)
            data = ledgers.read_blob(run_id, file)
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
