"""The digest chain of run ledgers: every record seals the one before it.

A record is sealed by the writer (:class:`store.ledger.LedgerWriter`) as it is appended:
``prev`` is the ``digest`` of the record before it (:data:`GENESIS` for the first) and
``digest`` is the sha256 of the record's canonical JSON (sorted keys, no spaces, the
form the ledger stores) without ``digest``. So a record edited by hand, even into valid
JSON, no longer matches its digest; a record removed, inserted or moved breaks the
``prev`` link of the one after it. The chain detects accidents and hand edits, not a
forger who recomputes it (there is no secret), and it cannot tell a tail cut off from
a crash: the last records are only as safe as the store.

A verifying read walks the chain and stops at the first record that does not hold
(:class:`Fault`: where it is, which record, what is wrong); the records before it are
the ones a writer may continue from. An incomplete last line (no newline: a writer
killed mid-write) is not a fault, it was never committed.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

GENESIS = "0" * 64
"""The ``prev`` of a ledger's first record."""

SEALS = ("type", "seq", "prev", "digest")
"""Fields the writer sets; a caller's record cannot carry them."""

NO_DIGEST = "no digest (a ledger written before records were chained)"


def canonical(rec: Mapping[str, Any]) -> bytes:
    """The one JSON form of a record (what a ledger line holds, without its newline).

    Raises:
        ValueError: NaN or an infinity (the writer stores them as null).
    """
    return json.dumps(rec, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def digest_of(rec: Mapping[str, Any]) -> str:
    """sha256 (hex) of the canonical JSON of ``rec`` without its ``digest``."""
    return hashlib.sha256(canonical({k: v for k, v in rec.items() if k != "digest"})).hexdigest()


def seal(rec: Mapping[str, Any], prev: str) -> dict[str, Any]:
    """``rec`` chained after the record whose digest is ``prev``."""
    out = {**rec, "prev": prev}
    out["digest"] = digest_of(out)
    return out


@dataclass(frozen=True)
class Fault:
    """The first place where a ledger's chain does not hold.

    Attributes:
        seq: the position of the first record that does not verify (0-based: the
            records before it verify).
        where: the ledger file or object and the line in it (1-based), for messages.
        reason: what is wrong (digest mismatch, not JSON, broken chain, ...).
        offset: the byte offset of that line in a local ledger file (where a repair
            cuts), None in an object store.
    """

    seq: int
    where: str
    reason: str
    offset: int | None = None

    def __str__(self) -> str:
        return f"{self.where} (record {self.seq}): {self.reason}"


@dataclass(frozen=True)
class Verified:
    """What a verifying read found.

    Attributes:
        records: the records that verify, in order: all of them, or those before
            :attr:`fault`.
        fault: the first record that does not verify, None if the chain holds.
        torn: bytes of an incomplete last record (ignored: not a fault).
    """

    records: tuple[dict[str, Any], ...]
    fault: Fault | None
    torn: int

    @property
    def head(self) -> str:
        """The digest the next record chains to."""
        return str(self.records[-1]["digest"]) if self.records else GENESIS


def _load(line: bytes) -> dict[str, Any] | None:
    try:
        rec = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return rec if isinstance(rec, dict) else None


def _sealed(rec: Mapping[str, Any]) -> str | None:
    """Why ``rec`` does not match its own digest (None if it does)."""
    if "digest" not in rec:
        return NO_DIGEST
    try:
        ok = digest_of(rec) == rec["digest"]
    except (TypeError, ValueError):  # NaN, or a value JSON cannot write back
        ok = False
    return None if ok else "digest mismatch: the record was changed after it was written"


def _linked(rec: Mapping[str, Any], seq: int, prev: str) -> str | None:
    """Why ``rec`` (sealed) cannot be record ``seq`` after digest ``prev``."""
    if rec.get("prev") != prev:
        return (f"broken chain: its prev is not the digest of record {seq - 1} "
                "(a record was removed, inserted or moved)" if seq else
                "broken chain: the first record does not start the chain")
    if rec.get("seq") != seq:
        return f"seq {rec.get('seq')!r} where {seq} was expected"
    return None


def _lines(data: bytes) -> list[tuple[int, bytes]]:
    """(byte offset, line without newline) of every complete line of ``data``."""
    out, pos = [], 0
    while (nl := data.find(b"\n", pos)) >= 0:
        out.append((pos, data[pos:nl]))
        pos = nl + 1
    return out


def verify_file(data: bytes, where: Callable[[int], str]) -> Verified:
    """Verify the bytes of a local ledger file (record ``n`` is line ``n + 1``).

    Args:
        data: the whole file.
        where: line number (1-based) -> where it is, for the fault.
    """
    torn = len(data) - (data.rfind(b"\n") + 1)
    out: list[dict[str, Any]] = []
    prev = GENESIS
    for n, (pos, line) in enumerate(_lines(data)):
        rec = _load(line)
        reason = ("not a JSON object" if rec is None
                  else _sealed(rec) or _linked(rec, n, prev))
        if reason is not None:
            return Verified(tuple(out), Fault(n, where(n + 1), reason, pos), torn)
        assert rec is not None
        out.append(rec)
        prev = str(rec["digest"])
    return Verified(tuple(out), None, torn)


def verify_objects(objects: Sequence[tuple[int, str, bytes]],
                   where: Callable[[str, int], str]) -> Verified:
    """Verify the record objects of an object-store ledger.

    Args:
        objects: (first seq, key, bytes) of every record object (one-record objects and
            merged segments; a seq in both is one record written twice, and both copies
            must be the same record).
        where: (key, line number) -> where it is, for the fault.
    """
    faults: list[Fault] = []  # faults inside objects, at the seq their line should hold
    by_seq: dict[int, dict[str, Any]] = {}
    at_line: dict[int, str] = {}  # seq -> where its (first) copy is
    torn = 0
    for first, key, data in objects:
        t = len(data) - (data.rfind(b"\n") + 1)
        if t:
            torn += t
            faults.append(Fault(first + len(_lines(data)), where(key, len(_lines(data)) + 1),
                                "incomplete record", None))
        for n, (_, line) in enumerate(_lines(data)):
            rec = _load(line)
            seq = rec.get("seq") if rec is not None else None
            at = seq if isinstance(seq, int) else first + n
            reason = "not a JSON object" if rec is None else _sealed(rec)
            if reason is None and rec is not None and isinstance(seq, int):
                other = by_seq.setdefault(seq, rec)
                at_line.setdefault(seq, where(key, n + 1))
                if other.get("digest") != rec.get("digest"):
                    reason = f"two different records with seq {seq}"
            if reason is not None:
                faults.append(Fault(at, where(key, n + 1), reason))
    out: list[dict[str, Any]] = []
    prev = GENESIS
    while len(out) in by_seq:
        rec = by_seq[len(out)]
        reason = _linked(rec, len(out), prev)
        if reason is not None:
            faults.append(Fault(len(out), at_line[len(out)], reason))
            break
        out.append(rec)
        prev = str(rec["digest"])
    end = len(out)
    later = [s for s in by_seq if s > end]
    if later and not any(f.seq <= end for f in faults):
        nxt = min(later)
        faults.append(Fault(end, at_line[nxt], f"broken chain: record {end} is missing "
                                               f"before record {nxt}"))
    # a torn record past the end is the crash a writer resumes from, not a fault
    faults = [f for f in faults if f.seq < end or later or f.reason != "incomplete record"]
    if not faults:
        return Verified(tuple(out), None, torn)
    fault = min(faults, key=lambda f: f.seq)
    return Verified(tuple(out[:fault.seq]), fault, torn)
