"""Several processes on one root: one artifact per address; a killed writer leaves nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from components import REGISTRY
from legbots_core.solid import CompileSettings
from store import address as addr
from store import maintenance
from store.artifacts import Store
from store.cache import StoreCache
from store.parts import get_robot
from tests.store._child import compile_robot, record_digest, robot_digest, solid_digest
from tests.store.conftest import child_env

N_PROCS = 8


def _wait_for(pred: object, timeout_s: float, procs: list[subprocess.Popen[str]]) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():  # type: ignore[operator]
        if time.monotonic() > deadline or any(p.poll() not in (None, 0) for p in procs):
            errs = [p.stderr.read() if p.stderr and p.poll() is not None else "" for p in procs]
            raise AssertionError(f"children did not get ready: {errs}")
        time.sleep(0.01)


@pytest.mark.slow
def test_eight_processes_compiling_one_robot_leave_one_artifact_each_and_read_the_same(
        store_url: tuple[str, dict[str, str]], store: Store, tmp_path: Path) -> None:
    url, env = store_url
    sync = tmp_path / "sync"
    sync.mkdir()
    procs = [subprocess.Popen([sys.executable, "-m", "tests.store._child", "compile", url,
                               str(sync), str(i)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=child_env(env)) for i in range(N_PROCS)]
    try:
        _wait_for(lambda: len(list(sync.glob("ready-*"))) == N_PROCS, 120.0, procs)
        (sync / "go").touch()  # all children start compiling at once
        outs = []
        for p in procs:
            out, err = p.communicate(timeout=120)
            assert p.returncode == 0, err
            outs.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    # every process read the same robot and the same parts, and compiled the same robot
    # whether it built it or loaded it
    assert len({o["robot"] for o in outs}) == 1
    assert len({o["record"] for o in outs}) == 1
    assert len({o["compiled"] for o in outs}) == 1
    assert len({tuple(o["solids"]) for o in outs}) == 1
    n_parts = len(outs[0]["solids"])
    assert n_parts >= 5
    # one artifact per address: the robot's parts and one robot record, all valid
    entries = list(store.entries())
    assert sorted(e.kind for e in entries) == ["part"] * n_parts + ["robot"]
    assert sorted(store.addresses()) == sorted(e.address for e in entries)
    assert maintenance.verify_all(store) == []
    if store.root.local is not None:
        assert store.root.children("tmp") == []  # losers cleaned up after themselves
    for o in outs:  # a robot hit reads one record; a robot miss looks every part up
        looked_up = o["stats"]["hits"] + o["stats"]["misses"]
        assert (o["stats"]["hits"], o["stats"]["misses"]) == (1, 0) or looked_up == n_parts + 1
    assert sum(o["stats"]["misses"] for o in outs) >= n_parts + 1
    # and this process reads the very same data, with one record read
    a, rec, solids, robot = compile_robot(StoreCache(store))
    assert a == outs[0]["robot"] and record_digest(rec) == outs[0]["record"]
    assert robot_digest(robot, rec) == outs[0]["compiled"]
    assert [solid_digest(s) for s in solids] == outs[0]["solids"]
    assert (store.stats().hits, store.stats().misses) == (1, 0)
    back = get_robot(store, a)
    assert back is not None and record_digest(back) == outs[0]["record"]


def test_a_writer_killed_during_publish_leaves_no_visible_partial_artifact(
        store_url: tuple[str, dict[str, str]], store: Store) -> None:
    url, env = store_url
    p = subprocess.Popen([sys.executable, "-m", "tests.store._child", "stall", url],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=child_env(env))
    try:
        assert p.stdout is not None
        line = p.stdout.readline()
        assert line.strip() == "READY", p.stderr.read() if p.stderr else ""
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL
    arm = REGISTRY["arm_u"]
    a = addr.part_address(arm, None, "u", CompileSettings())
    # the payload was written (local: under tmp/; S3: the objects), the manifest was not
    if store.root.local is not None:
        [leftover] = store.root.children("tmp")
        assert store.root.size(f"tmp/{leftover}") > 1000
        assert store.addresses() == []
    else:
        assert store.root.size("objects") > 1000
    assert not store.contains(a)
    assert store.get(a) is None
    assert list(store.entries()) == []
    assert store.stats().corrupt == 0
    # the next builder publishes normally; gc removes the abandoned local build
    cache = StoreCache(store)
    cache.solid(arm, None, arm.build().parts[0], CompileSettings())
    assert store.verify(a) is None and [e.address for e in store.entries()] == [a]
    if store.root.local is not None:
        assert maintenance.gc(store, tmp_max_age_s=0.0).tmp_removed == 1
        assert store.root.children("tmp") == []
