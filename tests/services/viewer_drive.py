"""Driving a Viewer by hand in a test: publish progress, let the viewer step (no serve loop)."""

from __future__ import annotations

import time
from collections.abc import Callable

from services import streaming as st
from services.coordinator import Progress
from services.viewer import Viewer


def drive(v: Viewer, hub: st.RunStream, p: Progress, until: Callable[[], object],
          timeout_s: float = 90.0, period_s: float = 0.05) -> None:
    """Publish ``p`` on ``hub`` (as the coordinator does after every evaluation) and step
    the viewer every ``period_s`` until ``until()`` is true or ``timeout_s`` passes."""
    session = st.open_client(v.ep)
    try:
        sub = st.StreamSubscriber(session, "*", frames=16)
        try:
            deadline = time.monotonic() + timeout_s
            while not until() and time.monotonic() < deadline:
                hub.progress(p)
                v._step(session, sub)
                time.sleep(period_s)
            v._step(session, sub)
        finally:
            sub.close()
    finally:
        session.close()
