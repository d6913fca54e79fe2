"""The watchdog's notes of a session (services/watchdog.py), on real processes.

The end-to-end cases (a SIGKILLed ``legbots submit`` leaves nothing) are in test_runtime;
these check the poll that skips the process table when no process was started.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest

from services import watchdog

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]


@pytest.fixture
def spawned() -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    yield procs
    for p in procs:
        p.kill()
        p.wait()


def test_a_started_process_is_listed_and_a_thread_is_not(
        spawned: list[subprocess.Popen[bytes]]) -> None:
    before = watchdog.pids()
    spawned.append(subprocess.Popen(SLEEPER))
    assert spawned[0].pid in watchdog.pids() - before
    listed = watchdog.pids()
    t = threading.Thread(target=time.sleep, args=(0.5,))
    t.start()
    try:
        assert threading.get_native_id() in listed  # this process, by its main thread's id
        assert t.native_id not in watchdog.pids()
    finally:
        t.join()


def test_a_poll_notes_a_marked_child_and_its_child_started_after_the_last_poll(
        spawned: list[subprocess.Popen[bytes]]) -> None:
    token = "t" + os.urandom(4).hex()
    notes = watchdog.Notes(os.getpid(), token)
    assert notes.poll() is True  # the first poll reads the table
    assert notes.noted == set()
    # A marked child of the "driver" (this process) with a child of its own, as a raylet
    # with a worker; and an unmarked child, which is not the session's.
    parent = subprocess.Popen([sys.executable, "-c",
                               "import subprocess, sys, time\n"
                               f"print(subprocess.Popen({SLEEPER!r}).pid, flush=True)\n"
                               "time.sleep(60)\n"],
                              env={**os.environ, watchdog.MARK: token},
                              stdout=subprocess.PIPE)
    spawned.append(parent)
    spawned.append(subprocess.Popen(SLEEPER))
    assert parent.stdout is not None
    grandchild = int(parent.stdout.readline())
    try:
        assert notes.poll() is True
        assert {p for p, _ in notes.noted} == {parent.pid, grandchild}, notes.noted
    finally:
        os.kill(grandchild, signal.SIGKILL)


def test_polls_without_a_new_process_skip_the_table_and_keep_their_notes(
        spawned: list[subprocess.Popen[bytes]]) -> None:
    token = "t" + os.urandom(4).hex()
    notes = watchdog.Notes(os.getpid(), token)
    spawned.append(subprocess.Popen(SLEEPER, env={**os.environ, watchdog.MARK: token}))
    assert notes.poll() is True and {p for p, _ in notes.noted} == {spawned[0].pid}
    kept = set(notes.noted)
    # Other programs may start processes between two polls (then the table is read
    # again): of 200 polls 5 ms apart, some find nothing new.
    scanned = []
    for _ in range(200):
        scanned.append(notes.poll())
        time.sleep(0.005)
    assert not all(scanned)
    assert notes.noted == kept


def test_a_child_polled_before_its_exec_is_the_sessions_once_it_has_exec_d() -> None:
    # Ray starts its processes with a preexec_fn: the forked child runs Python before the
    # exec that gives it the marked environment, and until then /proc shows this process's
    # environment. A poll in that window must not settle the child as not the session's.
    token = "t" + os.urandom(4).hex()
    notes = watchdog.Notes(os.getpid(), token)
    assert notes.poll() is True
    r, w = os.pipe()
    go_r, go_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: wait until polled, then exec a marked parent of a sleeper
        try:
            os.close(r)
            os.close(go_w)
            os.read(go_r, 1)
            os.dup2(w, 1)
            os.execve(sys.executable, [sys.executable, "-c",
                                       "import subprocess, sys, time\n"
                                       f"print(subprocess.Popen({SLEEPER!r}).pid, flush=True)\n"
                                       "time.sleep(60)\n"],
                      {**os.environ, watchdog.MARK: token})
        finally:
            os._exit(1)
    os.close(w)
    os.close(go_r)
    out = os.fdopen(r)
    grandchild = None
    try:
        assert notes.poll() is True  # the child is new, and not marked yet
        assert pid not in {p for p, _ in notes.ray} and notes.noted == set()
        os.write(go_w, b"x")
        grandchild = int(out.readline())
        assert notes.poll() is True  # the grandchild is new: the table is read again
        assert {p for p, _ in notes.noted} == {pid, grandchild}, notes.noted
    finally:
        for p in (grandchild, pid):
            if p is not None:
                os.kill(p, signal.SIGKILL)
        os.waitpid(pid, 0)
        os.close(go_w)
        out.close()
