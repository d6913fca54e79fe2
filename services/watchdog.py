"""A watchdog that stops an embedded Ray's processes when the process that started it ends.

Ray ties the daemons a driver starts (GCS, raylet, dashboard, autoscaler monitor) to
the driver with ``PR_SET_PDEATHSIG``, but not the processes the raylet starts: after
a SIGKILL of the driver the dashboard agent and the runtime-env agent wait for a GCS
that is gone (45-100 s measured), and a Ctrl-C during ``ray.init`` leaves them too.

The driver marks every process of its Ray session with an environment variable
(:data:`MARK` = a token; children inherit it, and the raylet passes its environment
on to the workers and agents it starts) and runs this module as a separate process,
in its own session (a terminal's Ctrl-C or hang-up does not reach it), holding the
write end of a pipe on its stdin. When the driver ends, however it ends, the pipe
reads end-of-file and the watchdog terminates every process that carries the token,
then exits. The driver closes the pipe itself after a normal ``ray.shutdown``, to
sweep up what is left without waiting for its own exit.

Standard library only: it runs as ``python -I services/watchdog.py TOKEN``.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Iterator

MARK = "LEGBOTS_RAY_SESSION"
"""The environment variable that marks the processes of one embedded Ray."""

GRACE_S = 2.0
"""Time a marked process gets to exit after SIGTERM before it is SIGKILLed."""


def marked(token: str, exclude: frozenset[int] = frozenset()) -> Iterator[int]:
    """Process ids whose initial environment holds ``MARK=token`` (readable ones only)."""
    needle = f"{MARK}={token}".encode()
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in exclude:
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                env = f.read().split(b"\0")
        except OSError:  # gone, or another user's
            continue
        if needle in env:
            yield int(entry)


def _signal_all(pids: list[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except OSError:  # already gone
            pass


def reap(token: str, exclude: frozenset[int] = frozenset(), rounds: int = 3) -> int:
    """SIGTERM every marked process, SIGKILL what is left after :data:`GRACE_S`.

    A few rounds: a dying raylet may still start a worker. Returns how many were
    signalled."""
    total = 0
    for _ in range(rounds):
        pids = list(marked(token, exclude))
        if not pids:
            break
        total += len(pids)
        _signal_all(pids, signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        while time.monotonic() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.05)
        _signal_all([p for p in pids if _alive(p)], signal.SIGKILL)
    return total


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its parent does not)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return False
    return stat[stat.rindex(b")") + 2:][:1] not in (b"Z", b"X")


def main(argv: list[str]) -> int:
    """Wait for end-of-file on stdin, then reap the processes marked with ``argv[1]``."""
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)  # only the driver's end decides
    token = argv[1]
    driver = os.getppid()
    while os.read(0, 4096):
        pass
    reap(token, exclude=frozenset({os.getpid(), driver}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
