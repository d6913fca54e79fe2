"""Store maintenance: gc keeps what runs reference (through the Merkle edges), summary counts."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from components import REGISTRY
from legbots_core.cache import RobotRecord
from legbots_core.solid import CompileSettings
from store import address as addr
from store import maintenance
from store.artifacts import Store
from store.ledger import LedgerWriter
from store.parts import get_or_build_part, put_robot
from tests.store.test_artifacts import flip_byte, payload_keys

S = CompileSettings()
ARM = REGISTRY["arm_u"]


def _fill(store: Store) -> tuple[str, list[str], list[str]]:
    """A referenced robot with two parts, and two unreferenced parts."""
    kept = []
    for h in (20, 21):
        get_or_build_part(store, ARM, {"Height": h}, "u", S)
        kept.append(addr.part_address(ARM, {"Height": h}, "u", S))
    robot = put_robot(store, {"robot": "r", "parts": kept},
                      RobotRecord({"n": 2}, {"x": np.zeros(3)}, "<robot/>", tuple(kept)))
    loose = []
    for h in (40, 41):
        get_or_build_part(store, ARM, {"Height": h}, "u", S)
        loose.append(addr.part_address(ARM, {"Height": h}, "u", S))
    with LedgerWriter(store.root, "run-a") as w:  # the ledger lives in the same root
        w.evaluation(candidate_id="c0", params={}, scores={"d": 1.0}, status="ok",
                     timings_s={}, robot_address=robot, seed=1, code_version="t")
    return robot, kept, loose


def test_gc_by_age_keeps_referenced_robots_and_their_parts(store: Store) -> None:
    local_store = store  # local and S3 roots: the ledger is read from the root either way
    robot, kept, loose = _fill(local_store)
    dry = maintenance.gc(local_store, older_than_s=-1.0, dry_run=True)
    assert sorted(dry.deleted) == sorted(loose)
    assert len(list(local_store.entries())) == 5  # nothing deleted on a dry run
    r = maintenance.gc(local_store, older_than_s=-1.0)
    assert set(r.kept) == {robot, *kept}
    assert sorted(r.deleted) == sorted(loose) and r.freed_bytes > 0
    assert sorted(e.address for e in local_store.entries()) == sorted([robot, *kept])
    assert maintenance.verify_all(local_store) == []


def test_gc_without_a_policy_deletes_nothing(local_store: Store) -> None:
    _fill(local_store)
    assert maintenance.gc(local_store).deleted == ()
    assert maintenance.gc(local_store, older_than_s=3600.0).deleted == ()  # all are young
    assert len(list(local_store.entries())) == 5


def test_gc_by_size_deletes_unreferenced_oldest_first(local_store: Store) -> None:
    _robot, _kept, loose = _fill(local_store)
    total = sum(e.size for e in local_store.entries())
    one = next(e.size for e in local_store.entries() if e.address == loose[0])
    r = maintenance.gc(local_store, max_bytes=total - one)
    assert r.deleted == (loose[0],)  # the older of the two loose parts suffices
    assert r.remaining_bytes <= total - one
    r0 = maintenance.gc(local_store, max_bytes=0)
    assert r0.deleted == (loose[1],)  # referenced artifacts are never deleted


def test_verify_names_the_robot_that_references_a_missing_part(local_store: Store) -> None:
    robot, kept, _loose = _fill(local_store)
    local_store.delete(kept[0])
    [p] = maintenance.verify_all(local_store)
    assert (p.address, p.ref, p.repaired) == (robot, kept[0], False)
    assert p.reason == f"robot {robot[:12]} (r) references missing part {kept[0][:12]}"


def _corrupt(store: Store, address: str) -> None:
    flip_byte(store, next(k for k in payload_keys(store, address) if "/vertices/c/" in k), at=40)


def test_verify_reports_a_corrupt_part_and_each_robot_that_references_it(store: Store) -> None:
    robot, kept, _loose = _fill(store)
    _corrupt(store, kept[1])
    bad_part, bad_ref = maintenance.verify_all(store)
    assert bad_part.address == kept[1] and bad_part.reason == (
        f"part {kept[1][:12]} (arm_u u): payload digest mismatch")
    assert bad_ref.reason == (f"robot {robot[:12]} (r) references corrupt part "
                              f"{kept[1][:12]} (arm_u u)")
    assert not (bad_part.repaired or bad_ref.repaired)
    assert len(list(store.entries())) == 5  # without repair nothing moves


def test_repair_quarantines_a_corrupt_part_and_the_robots_that_reference_it(store: Store) -> None:
    robot, kept, loose = _fill(store)
    _corrupt(store, kept[1])
    problems = maintenance.verify_all(store, repair=True)
    assert [(p.address, p.repaired) for p in problems] == [(kept[1], True), (robot, True)]
    assert maintenance.verify_all(store) == []  # no record is left pointing at nothing
    assert sorted(e.address for e in store.entries()) == sorted([kept[0], *loose])
    assert len(store.root.children("quarantine")) == 2


def test_summary_counts_kinds_and_sums_flushed_counters(local_store: Store) -> None:
    _fill(local_store)
    local_store.flush_stats()
    s = maintenance.summary(local_store)
    assert s.counts == {"part": 4, "robot": 1}
    assert s.bytes["part"] > 0 and s.runs == 1 and s.quarantined == 0
    assert (s.stats.misses, s.stats.hits) == (4, 0)
    assert s.stats.bytes_written == pytest.approx(local_store.stats().bytes_written)


def test_gc_keeps_an_old_part_that_a_young_unlogged_robot_uses(local_store: Store) -> None:
    get_or_build_part(local_store, ARM, {"Height": 30}, "u", S)
    old = addr.part_address(ARM, {"Height": 30}, "u", S)
    time.sleep(0.4)
    robot = put_robot(local_store, {"robot": "young", "parts": [old]},
                      RobotRecord({"n": 1}, {}, "<robot/>", (old,)))  # no ledger names it
    r = maintenance.gc(local_store, older_than_s=0.2)
    assert r.deleted == () and local_store.verify(old) is None
    assert maintenance.verify_all(local_store) == []
    assert robot in {e.address for e in local_store.entries("robot")}


def test_summary_counts_a_stats_file_written_before_a_counter_existed(local_store: Store) -> None:
    old = {"hits": 2, "misses": 1, "corrupt": 0, "bytes_read": 10, "bytes_written": 20,
           "build_s": 0.5, "hit_rate": 2 / 3}  # no "incomplete"
    local_store.root.write("stats/old.json", json.dumps(old).encode())
    local_store.count(incomplete=1, misses=1)
    local_store.flush_stats()
    st = maintenance.summary(local_store).stats
    assert (st.hits, st.misses, st.incomplete, st.build_s) == (2, 2, 1, 0.5)
