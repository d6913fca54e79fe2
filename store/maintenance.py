"""Store maintenance: summary, verification with repair, garbage collection.

``gc`` keeps every artifact that a run ledger references (the robots named by
evaluation records) and, transitively, every artifact those reference (their
parts: the Merkle edges). Of the rest it deletes those older than a given age
and then, oldest first, as many as needed to bring the store under a given
size. Builds abandoned in ``tmp/`` for over an hour are removed as well.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace

from legbots_core.cache import CacheStats
from store import ledger
from store.artifacts import Entry, Store
from store.roots import now

TMP_MAX_AGE_S = 3600.0
"""Age after which an unpublished build in ``tmp/`` is abandoned (s)."""


@dataclass(frozen=True)
class Summary:
    """What ``legbots store info`` shows.

    Attributes:
        url: the root.
        counts: artifacts by kind.
        bytes: payload and manifest bytes of the artifacts, by kind.
        quarantined: entries in ``quarantine/``.
        runs: run ledgers.
        stats: counters flushed by processes (summed).
    """

    url: str
    counts: dict[str, int]
    bytes: dict[str, int]
    quarantined: int
    runs: int
    stats: CacheStats


def summary(store: Store) -> Summary:
    """Counts, sizes and the summed counters of ``store``."""
    counts: Counter[str] = Counter()
    sizes: Counter[str] = Counter()
    for e in store.entries():
        counts[e.kind] += 1
        sizes[e.kind] += e.size
    total = CacheStats()
    names = store.root.children("stats")
    if names:
        raw = store.root.read_many([f"stats/{n}" for n in names if n.endswith(".json")])
        for data in raw.values():
            try:
                d = json.loads(data)
                # a counter added later is absent from older files: 0 there
                total = replace(total, **{
                    f.name: getattr(total, f.name) + (float if f.name == "build_s" else int)(
                        d.get(f.name, 0)) for f in fields(CacheStats)})
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
    runs = len(ledger.runs(store.root))
    return Summary(store.url, dict(counts), dict(sizes), len(store.root.children("quarantine")),
                   runs, total)


SHORT = 12
"""Hex digits of an address in verification messages (``store ls`` lists them whole)."""


@dataclass(frozen=True)
class Problem:
    """One artifact that failed verification."""

    address: str
    reason: str
    repaired: bool = False


def verify_all(store: Store, repair: bool = False) -> list[Problem]:
    """Verify every artifact; with ``repair``, quarantine the bad ones.

    Also reports artifacts referencing addresses that are not in the store.
    Repair only moves bad artifacts aside: the next compile rebuilds them.
    """
    problems: list[Problem] = []
    present = set(store.addresses())
    for a in sorted(present):
        reason = store.verify(a)
        if reason is not None:
            moved = store.quarantine(a) if repair else False
            problems.append(Problem(a, reason, moved))
    for e in store.entries():
        missing = [r for r in e.refs if r not in present]
        if missing:
            problems.append(Problem(e.address, f"references missing artifact(s) "
                                    f"{', '.join(m[:12] for m in missing)}"))
    return problems


@dataclass(frozen=True)
class GcResult:
    """What ``gc`` did (or would do, with ``dry_run``).

    Attributes:
        kept: addresses kept because a run references them (directly or not).
        deleted: addresses deleted.
        freed_bytes: their total size.
        tmp_removed: abandoned temporary builds removed.
        remaining_bytes: size of the artifacts left.
    """

    kept: tuple[str, ...]
    deleted: tuple[str, ...]
    freed_bytes: int
    tmp_removed: int = 0
    remaining_bytes: int = 0


def live_set(store: Store, roots: Iterable[str]) -> set[str]:
    """``roots`` and everything they reference, transitively (by manifest refs)."""
    refs = {e.address: e.refs for e in store.entries()}
    live: set[str] = set()
    stack = [r for r in roots if r in refs]
    while stack:
        a = stack.pop()
        if a in live:
            continue
        live.add(a)
        stack.extend(r for r in refs.get(a, ()) if r not in live)
    return live


def gc(store: Store, *, older_than_s: float | None = None, max_bytes: int | None = None,
       dry_run: bool = False, tmp_max_age_s: float = TMP_MAX_AGE_S,
       keep: Iterable[str] = ()) -> GcResult:
    """Delete unreferenced artifacts by age, then by size (oldest first).

    With neither ``older_than_s`` nor ``max_bytes`` nothing but abandoned
    temporary builds (older than ``tmp_max_age_s``, s) is removed. ``keep``
    adds addresses to keep (with what they reference).

    """
    referenced = ledger.referenced_addresses(store.root)
    referenced |= set(keep)
    live = live_set(store, referenced)
    entries: list[Entry] = sorted(store.entries(), key=lambda e: (e.created_unix, e.address))
    t = now()
    doomed: list[Entry] = []
    if older_than_s is not None:
        doomed = [e for e in entries if e.address not in live and t - e.created_unix > older_than_s]
    total = sum(e.size for e in entries) - sum(e.size for e in doomed)
    if max_bytes is not None:
        gone = {e.address for e in doomed}
        for e in entries:
            if total <= max_bytes:
                break
            if e.address not in live and e.address not in gone:
                doomed.append(e)
                total -= e.size
    # a part that a surviving robot references survives with it (a young robot record no
    # ledger names yet may reuse an old part)
    while True:
        gone = {e.address for e in doomed}
        used = {r for e in entries if e.address not in gone for r in e.refs}
        kept = [e for e in doomed if e.address not in used]
        if len(kept) == len(doomed):
            break
        doomed = kept
    total = sum(e.size for e in entries) - sum(e.size for e in doomed)
    tmp_removed = 0
    if store.root.local is not None:
        for name in store.root.children("tmp"):
            if t - store.root.mtime(f"tmp/{name}") > tmp_max_age_s:
                tmp_removed += 1
                if not dry_run:
                    store.root.remove(f"tmp/{name}")
    if not dry_run:
        for e in doomed:
            store.delete(e.address)
    return GcResult(tuple(sorted(live)), tuple(e.address for e in doomed),
                    sum(e.size for e in doomed), tmp_removed, total)
