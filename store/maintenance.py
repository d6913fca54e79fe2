"""Store maintenance: summary, verification with repair, garbage collection.

``verify_all`` checks every artifact and every reference; its repair
quarantines bad artifacts and the records that reference them (so no record
is left pointing at nothing) and leaves the rebuild to the next compile.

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
    """One artifact that failed verification.

    Attributes:
        address: the artifact at fault: the bad one, or the one whose reference is broken.
        reason: one line naming it and what is wrong, with kinds and short addresses
            (``robot 41253041aae7 (r01) references corrupt part 00cc9009fb78 (arm_u u)``).
        repaired: whether ``repair`` moved it into ``quarantine/`` (the next compile
            rebuilds it).
        ref: the referenced address that is missing or bad, for a broken reference.
    """

    address: str
    reason: str
    repaired: bool = False
    ref: str | None = None


def _label(address: str, entry: Entry | None, kind: str = "artifact") -> str:
    """``robot 41253041aae7 (r01)``: kind, short address and, from its inputs, a name."""
    if entry is None:
        return f"{kind} {address[:SHORT]}"
    k = entry.key
    name = k.get("key", {}).get("robot") if entry.kind == "robot" else (
        " ".join(str(k[f]) for f in ("component", "solid") if f in k)
        or k.get("tree", {}).get("name"))
    return f"{entry.kind} {address[:SHORT]}" + (f" ({name})" if name else "")


REF_KIND = {"robot": "part"}
"""What an artifact of each kind references (names a reference whose manifest is gone)."""


def verify_all(store: Store, repair: bool = False) -> list[Problem]:
    """Verify every artifact and every reference; with ``repair``, quarantine the bad ones.

    An artifact is bad if its manifest or payload fails verification, or if it
    references an artifact that is absent or bad (transitively: a robot record
    whose part is corrupt is reported, one line per broken reference). Repair
    quarantines both, so that the store holds no record whose parts are gone:
    robot records are cheap to rebuild, and the next compile of the robot is a
    miss that rebuilds the missing parts and loads the intact ones (content
    addressing). Nothing is rebuilt here (the store knows no components).
    """
    entries = {e.address: e for e in store.entries()}
    present = set(store.addresses())
    problems: list[Problem] = []
    bad: dict[str, str] = {}  # address -> "corrupt" | "incomplete"
    for a in sorted(present):
        reason = store.verify(a)
        if reason is None:
            continue
        bad[a] = "corrupt"
        what = reason.removeprefix(f"{a}: ")
        problems.append(Problem(a, f"{_label(a, entries.get(a))}: {what}",
                                store.quarantine(a) if repair else False))
    changed = True
    while changed:  # a broken reference makes the referencing artifact bad in turn
        changed = False
        for a, e in entries.items():
            broken = [r for r in e.refs if r in bad or r not in present]
            if a in bad or not broken:
                continue
            bad[a], changed = "incomplete", True
            moved = store.quarantine(a) if repair else False
            for r in broken:
                state = bad.get(r, "missing")
                ref = _label(r, entries.get(r), REF_KIND.get(e.kind, "artifact"))
                problems.append(Problem(a, f"{_label(a, e)} references {state} {ref}", moved, r))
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
