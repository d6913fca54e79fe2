"""Helpers shared by the tests (plain functions; the fixtures are in the conftest files).

``free_port`` and ``free_endpoint`` take a port the kernel picks on loopback, so tests
never collide with each other, with a campaign or with a user's viewer.
"""

from __future__ import annotations

import hashlib
import json
import socket
import time
from collections.abc import Callable
from typing import Any

TINY = """
[experiment]
name = "tiny"
seed = 5

[robot]
id = "r01"
[robot.fixed]
BODY = 20
L1 = 45
L2 = 65
L3 = 75

[task]
name = "walk"
duration_s = 0.3

[gait]
search = ["z", "freq", "dx", "lH"]

[simulation]
backlash = false

[optimizer]
restarts = 0
popsize = 4

[budget]
max_evaluations = 15

[workers]
count = 2

[streaming]
enabled = false
"""
"""Four gait parameters on a fixed r01, 0.3 s episodes: generations of 5, 4 and 4 (x0
re-injected into the first), then a closing generation spends the last 2 of the 15."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on now on ``host`` (the kernel's pick)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_endpoint() -> str:
    """A loopback zenoh TCP endpoint nobody listens on (``tcp/127.0.0.1:<port>``)."""
    return f"tcp/127.0.0.1:{free_port()}"


def wait_for(cond: Callable[[], Any], timeout_s: float = 5.0) -> Any:
    """Poll ``cond`` until it is truthy or the timeout; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.01)
    return cond()


def kill_after_evaluations(args: list[str], root: Any, rid: str, n: int = 7,
                           timeout_s: float = 120.0) -> None:
    """Run ``args`` (a coordinator child) in the repo and SIGKILL it once run ``rid``'s
    ledger under ``root`` holds ``n`` evaluation records (or after ``timeout_s``)."""
    import signal
    import subprocess
    from pathlib import Path

    from store import ledger as ledgers

    child = subprocess.Popen(args, cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            done = 0
            if rid in ledgers.runs(root):
                done = sum(1 for r in ledgers.read(root, rid).records
                           if r["type"] == "evaluation")
            if done >= n:
                break
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=30)


def artifact_digest(store: Any, address: str) -> str:
    """A sha256 of every byte of the artifact at ``address`` of ``store`` (a
    :class:`store.artifacts.Store`): its attributes and each array's name, dtype, shape
    and data."""
    art = store.get(address)
    assert art is not None, address
    h = hashlib.sha256(json.dumps(dict(art.attrs), sort_keys=True).encode())
    for name in sorted(art.arrays):
        a = art.arrays[name]
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()
