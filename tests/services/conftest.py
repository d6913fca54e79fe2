"""Fixtures for the service tests: one real local Ray (2 CPUs) for the whole session, a
zenoh hub on a free loopback endpoint and a client session connected to it."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh
from ray._private import state as ray_state

from services import actors
from services import streaming as st
from tests.store.conftest import (  # noqa: F401  (the moto S3 server; a fresh root on each kind)
    s3_endpoint,
    store_url,
)
from tests.support import free_endpoint


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[actors.Runtime]:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    rt = actors.connect(num_cpus=2, dashboard=False)
    yield rt
    actors.shutdown(rt)


@pytest.fixture
def hub() -> Iterator[st.RunStream]:
    """The hub of run ``run-a`` on a free loopback endpoint."""
    with st.RunStream("run-a", free_endpoint()) as run:
        yield run


@pytest.fixture
def zenoh_pair(hub: st.RunStream) -> Iterator[tuple[st.RunStream, zenoh.Session]]:
    """The hub and a client session connected to it (closed after the test)."""
    s = st.open_client(hub.endpoint)
    try:
        yield hub, s
    finally:
        s.close()


def busy_evaluators(names: list[str]) -> dict[str, int]:
    """Process ids of the named actors that are alive and running an evaluation now.

    Read afresh from the cluster's actor table (a restarted actor has a new process)
    and the processes' titles (``ray::Evaluator.evaluate`` while a call runs)."""
    found = {}
    for info in ray_state.actors(actor_state_name="ALIVE").values():
        if info["Name"] in names:
            try:
                with open(f"/proc/{info['Pid']}/cmdline", "rb") as f:
                    title = f.read()
            except OSError:
                continue
            if title.startswith(b"ray::Evaluator.evaluate"):
                found[info["Name"]] = int(info["Pid"])
    return found


class Burst(threading.Thread):
    """SIGKILLs evaluator processes of a run while they evaluate: ``kills`` of them,
    ``every_s`` apart, taking the actors in turn (whichever is evaluating)."""

    def __init__(self, run_id: str, workers: int, kills: int, every_s: float,
                 timeout_s: float = 180.0) -> None:
        super().__init__(daemon=True)
        self.names = [f"{run_id}-eval-{k}" for k in range(workers)]
        self.kills, self.every_s, self.timeout_s = kills, every_s, timeout_s
        self.killed: list[int] = []
        self.done = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        turn = 0
        while len(self.killed) < self.kills and not self.done.is_set() \
                and time.monotonic() < deadline:
            busy = busy_evaluators(self.names)
            order = self.names[turn:] + self.names[:turn]
            pid = next((busy[n] for n in order if busy.get(n) not in (None, *self.killed)), None)
            if pid is None:
                self.done.wait(0.02)
                continue
            os.kill(pid, signal.SIGKILL)
            self.killed.append(pid)
            turn = (turn + 1) % len(self.names)
            self.done.wait(self.every_s)

    def __enter__(self) -> Burst:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.done.set()
        self.join(timeout=30)
