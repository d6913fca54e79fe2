"""A watchdog that stops an embedded Ray's processes when the process that started it ends.

Ray ties the daemons a driver starts (GCS, raylet, dashboard, autoscaler monitor) to
the driver with ``PR_SET_PDEATHSIG``, but not the processes the raylet starts: after
a SIGKILL of the driver the dashboard agent and the runtime-env agent wait for a GCS
that is gone (45-100 s measured), and a Ctrl-C during ``ray.init`` leaves them too.

The driver runs this module as a separate process, in its own session (a terminal's
Ctrl-C or hang-up does not reach it), holding the write end of a pipe on its stdin.
While the driver lives, the watchdog notes its descendants every :data:`POLL_S` in which
a process was created (:class:`Notes`; once the driver is gone they are reparented, and
no longer found by ancestry); the driver also marks every process its ``ray.init``
starts with an environment variable (:data:`MARK` = a token, inherited down to the
raylet's workers and agents), which catches processes younger than the last poll (a
process that rewrites its title, as Ray's do, may hide its environment, hence both).
When the driver ends, however it ends, the pipe reads end-of-file and the watchdog
terminates every noted or marked process and their descendants, then exits. The driver
closes the pipe itself after a normal ``ray.shutdown``, to sweep up what is left without
waiting for its own exit.

Standard library only: it runs as ``python -I services/watchdog.py TOKEN``.
"""

from __future__ import annotations

import os
import select
import signal
import sys
import time
from collections.abc import Iterator

MARK = "LEGBOTS_RAY_SESSION"
"""The environment variable that marks the processes of one embedded Ray."""

POLL_S = 0.5
"""How often the watchdog notes the driver's descendants."""

GRACE_S = 2.0
"""Time a marked process gets to exit after SIGTERM before it is SIGKILLed."""


def _is_marked(pid: int, needle: bytes) -> bool:
    try:
        with open(f"/proc/{pid}/environ", "rb") as f:
            return needle in f.read().split(b"\0")
    except OSError:  # gone, or another user's
        return False


def pids() -> frozenset[int]:
    """The ids of the processes /proc lists now (threads are not listed)."""
    return frozenset(int(e) for e in os.listdir("/proc") if e.isdigit())


def marked(token: str, exclude: frozenset[int] = frozenset()) -> Iterator[int]:
    """Process ids whose environment (as /proc shows it) holds ``MARK=token``."""
    needle = f"{MARK}={token}".encode()
    return (pid for pid in pids() - exclude if _is_marked(pid, needle))


Proc = tuple[int, bytes]
"""A process: its pid and its start time (against pid reuse)."""


def _stat(pid: int) -> tuple[int, bytes, bytes] | None:
    """``pid``'s parent, state and start time, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read()
    except OSError:
        return None
    rest = fields[fields.rindex(b")") + 2:].split()
    return int(rest[1]), rest[0], rest[19]


def _table(listed: frozenset[int] | None = None) -> dict[int, tuple[int, bytes, bytes]]:
    """Parent, state and start time of each process of ``listed`` (None: :func:`pids`)
    that is still there."""
    return {pid: st for pid in (pids() if listed is None else listed)
            if (st := _stat(pid)) is not None}


def descendants(roots: set[int], table: dict[int, tuple[int, bytes, bytes]]) -> set[Proc]:
    """The live processes below ``roots`` (and the roots) in a process table."""
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    seen, todo = set(), list(roots)
    while todo:
        pid = todo.pop()
        if pid in seen or pid not in table:
            continue
        seen.add(pid)
        todo += children.get(pid, [])
    return {(p, table[p][2]) for p in seen if table[p][1] not in (b"Z", b"X")}


def _signal_all(procs: set[Proc], sig: int) -> None:
    for pid, _ in procs:
        try:
            os.kill(pid, sig)
        except OSError:  # already gone
            pass


def _alive(procs: set[Proc]) -> set[Proc]:
    """Those of ``procs`` still running (same start time; a zombie does not run)."""
    out = set()
    for pid, start in procs:
        st = _stat(pid)
        if st is not None and st[2] == start and st[1] not in (b"Z", b"X"):
            out.add((pid, start))
    return out


def reap(token: str, noted: set[Proc], exclude: frozenset[int] = frozenset(),
         rounds: int = 3) -> int:
    """SIGTERM the noted and marked processes and their descendants, SIGKILL what is
    left after :data:`GRACE_S`; a few rounds (a dying raylet may still start a worker).

    Returns how many were signalled."""
    total = 0
    for _ in range(rounds):
        table = _table()
        roots = {p for p, _ in _alive(noted)} | set(marked(token, exclude))
        procs = {p for p in descendants(roots, table) if p[0] not in exclude}
        if not procs:
            break
        total += len(procs)
        _signal_all(procs, signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        while time.monotonic() < deadline and _alive(procs):
            time.sleep(0.05)
        _signal_all(_alive(procs), signal.SIGKILL)
        noted = _alive(noted)
    return total


class Notes:
    """The processes of one session, noted by :meth:`poll` while the driver lives.

    A poll reads every process's stat only when /proc lists a process it did not list at
    the poll before: without a new process nothing can have joined the session (the
    kernel hands out pids in turn, so a new process has a new pid until they wrap), and
    those that end or are reparented were noted already. An embedded Ray in its steady
    state starts no process, so most polls list one directory instead of reading every
    process's stat (docs/sim-speed.md, End to end).

    Args:
        driver: the process whose ``ray.init`` started the session.
        token: the session's :data:`MARK` value.
    """

    def __init__(self, driver: int, token: str) -> None:
        self.driver = driver
        self.needle = f"{MARK}={token}".encode()
        self.ray: set[Proc] = set()  # those ray.init started (marked): the session's roots
        self.noted: set[Proc] = set()
        self._listed: frozenset[int] | None = None

    def poll(self) -> bool:
        """Note the session's processes now; whether the process table was read."""
        listed = pids()  # before the table: a process started meanwhile is new next time
        new = self._listed is None or not listed <= self._listed
        self._listed = listed
        if not new:
            return False
        table = _table(listed)
        for pid, (ppid, _, start) in table.items():
            # An unmarked child is looked at again at every read of the table: Ray forks
            # its processes and runs Python in the child before the exec that gives it
            # its environment, and until then /proc shows the driver's first one.
            if ppid == self.driver and (pid, start) not in self.ray \
                    and _is_marked(pid, self.needle):
                self.ray.add((pid, start))
        self.noted |= descendants({p for p, _ in _alive(self.ray)}, table)
        return True


def main(argv: list[str]) -> int:
    """Note the driver's descendants until end-of-file on stdin, then reap them and the
    processes marked with ``argv[1]``."""
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)  # only the driver's end decides
    token = argv[1]
    me, driver = os.getpid(), os.getppid()
    notes = Notes(driver, token)
    while True:
        readable, _, _ = select.select([0], [], [], POLL_S)
        if readable and not os.read(0, 4096):
            break
        notes.poll()
    noted = {p for p in notes.noted if p[0] not in (me, driver)}
    reap(token, noted, exclude=frozenset({me, driver}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
