"""Run ledgers: an append-only JSON-lines record of one optimization run.

Layout under a local root::

    runs/<run id>/ledger.jsonl          one JSON object per line
    runs/<run id>/lock                  held (flock) by the single writer
    runs/<run id>/blobs/<name>.bin      optimizer checkpoints (bytes)

Each line is a record with ``type`` (``evaluation``, ``generation``,
``checkpoint`` or ``note``), a ``seq`` number counting from 0 and the
record's fields. A record is committed when its terminating newline is on
disk: readers ignore a last line without one (a writer killed mid-line), and
a writer reopening the ledger truncates that torn tail before appending, so
earlier records are never touched. Readers may read while the run goes on
(:func:`read` with ``offset`` continues where the last read stopped).

One writer per run is enforced with an exclusive, non-blocking ``flock`` on
``lock``; the kernel releases it when the writer dies.

Object stores (S3) cannot append: there the same records would go into one
object per generation (``ledger/<generation>.jsonl``, written whole), with the
same reader; only local roots (including POSIX shared filesystems with
working ``flock``) are implemented here.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from legbots_core.cache import CacheError
from store import address as addr

_RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")
_BLOB = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")
LEDGER = "ledger.jsonl"


class LedgerError(CacheError):
    """A ledger that cannot be opened or written (bad run id, second writer)."""


def run_dir(root: Path, run_id: str) -> Path:
    """``root/runs/<run_id>`` after validating ``run_id``.

    Raises:
        LedgerError: a run id that is not a plain name (letters, digits, ``_.-``).
    """
    if not isinstance(run_id, str) or _RUN_ID.fullmatch(run_id) is None or ".." in run_id:
        raise LedgerError(f"invalid run id {run_id!r}: use letters, digits, '_', '.', '-'")
    return root / "runs" / run_id


@dataclass(frozen=True)
class Records:
    """What a read returned.

    Attributes:
        records: the complete records, in order.
        offset: byte offset to continue from.
        torn: bytes of an incomplete last line that were ignored.
        skipped: complete lines that were not valid JSON objects (reported, not returned).
    """

    records: tuple[dict[str, Any], ...]
    offset: int
    torn: int
    skipped: int


def read(root: Path, run_id: str, offset: int = 0) -> Records:
    """The complete records of a run from byte ``offset`` on (safe during writes).

    Raises:
        LedgerError: bad run id or no such run.
    """
    path = run_dir(root, run_id) / LEDGER
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            data = f.read()
    except FileNotFoundError:
        raise LedgerError(f"no ledger for run {run_id!r} in {root}") from None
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
    return Records(tuple(out), offset + end, len(data) - end, skipped)


def runs(root: Path) -> list[str]:
    """The run ids that have a ledger under ``root``."""
    base = root / "runs"
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if (p / LEDGER).is_file())


def referenced_addresses(root: Path) -> set[str]:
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


class LedgerWriter:
    """The single writer of one run's ledger (use as a context manager).

    Args:
        root: a local store root.
        run_id: the run's name (letters, digits, ``_.-``).

    Raises:
        LedgerError: bad run id, or another process is writing this run.
    """

    def __init__(self, root: Path, run_id: str) -> None:
        self.dir = run_dir(root, run_id)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.dir / "lock", "a+b")  # held for the writer's life
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise LedgerError(f"run {run_id!r} is being written by another process") from None
        path = self.dir / LEDGER
        self._f: BinaryIO = open(path, "a+b")
        self._f.seek(0)
        data = self._f.read()
        end = data.rfind(b"\n") + 1
        if end < len(data):  # a torn last line from a crash: drop it, keep the rest
            self._f.truncate(end)
        self.torn_dropped = len(data) - end
        self.seq = sum(1 for _ in data[:end].splitlines())
        self.run_id = run_id

    def __enter__(self) -> LedgerWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Flush and release the writer lock."""
        if not self._f.closed:
            self._f.close()
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    def append(self, type_: str, fields: Mapping[str, Any]) -> int:
        """Append one record (flushed and fsynced); returns its ``seq``.

        Raises:
            LedgerError: fields that are not JSON-able (NaN and infinities become null).
        """
        rec = {"type": type_, "seq": self.seq, **_jsonable(dict(fields))}
        line = json.dumps(rec, sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n"
        self._f.write(line.encode())
        self._f.flush()
        os.fsync(self._f.fileno())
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
        blobs = self.dir / "blobs"
        blobs.mkdir(exist_ok=True)
        tmp = blobs / f".{name}.partial"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, blobs / f"{name}.bin")
        return self.append("checkpoint", {"name": name, "size": len(data),
                                          "sha256": hashlib.sha256(data).hexdigest()})


def load_checkpoint(root: Path, run_id: str, name: str | None = None) -> bytes | None:
    """The latest (or the named) recorded checkpoint, verified; None if there is none.

    Raises:
        LedgerError: the blob is missing or its sha256 differs from the record.
    """
    recs = [r for r in read(root, run_id).records if r.get("type") == "checkpoint"
            and (name is None or r.get("name") == name)]
    if not recs:
        return None
    rec = recs[-1]
    path = run_dir(root, run_id) / "blobs" / f"{rec['name']}.bin"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LedgerError(f"run {run_id!r}: checkpoint {rec['name']!r} is missing") from None
    if hashlib.sha256(data).hexdigest() != rec["sha256"]:
        raise LedgerError(f"run {run_id!r}: checkpoint {rec['name']!r} is corrupt")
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
