"""The viewer's side: every live state of one run (or of all), and robots' geometry.

A subscriber reads on handler channels, never callbacks (a callback left declared hangs
the interpreter at exit); frames go through a ring, so the newest win.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from services.live_codecs import (
    Frame,
    Geometry,
    chunk,
    decode_frame,
    decode_geometry,
    eval_key,
    geometry_key,
    progress_key,
)

log = logging.getLogger("legbots.streaming")


@dataclass(frozen=True)
class Event:
    """One thing a subscriber received.

    Attributes:
        kind: ``frame``, ``meta``, ``progress`` or ``alive``.
        run: the run id (``alive``: the token key's run).
        ev: the evaluation id (``frame``/``meta``), else ``""``.
        frame: the decoded frame (``frame``).
        data: the JSON (``meta``/``progress``); for ``alive``, ``key`` and ``alive`` (bool).
    """

    kind: str
    run: str
    ev: str = ""
    frame: Frame | None = None
    data: Mapping[str, Any] = field(default_factory=dict)


class StreamSubscriber:
    """Everything a viewer or watcher reads, on handler channels (no callbacks: no exit hang).

    Frames go through a ring (the newest win); malformed payloads are counted in
    :attr:`rejected` and logged, never raised.

    Args:
        session: an open session (not closed here).
        run: one run id, or ``*`` for every run.
        frames: ring size for frames.
    """

    def __init__(self, session: zenoh.Session, run: str = "*", frames: int = 64) -> None:
        if run != "*":
            chunk(run)
        ring = zenoh.handlers.RingChannel
        self._subs = [
            session.declare_subscriber(eval_key(run, "*", "frame"), ring(frames)),
            session.declare_subscriber(eval_key(run, "*", "meta"), ring(256)),
            session.declare_subscriber(progress_key(run), ring(64)),
            session.liveliness().declare_subscriber("legbots/alive/**", ring(256),
                                                    history=True),
        ]
        self.rejected = 0

    def _reject(self, key: str, why: object) -> None:
        self.rejected += 1
        if self.rejected <= 5 or self.rejected % 1000 == 0:
            log.warning("ignored %s: %s (%d ignored)", key, why, self.rejected)

    def _event(self, sample: Any) -> Event | None:
        key = str(sample.key_expr)
        parts = key.split("/")
        if parts[1] == "alive":
            run = parts[3] if len(parts) > 3 else ""
            return Event("alive", run, data={"key": key,
                                             "alive": sample.kind == zenoh.SampleKind.PUT})
        data = sample.payload.to_bytes()
        try:
            if parts[-1] == "frame":
                return Event("frame", parts[2], parts[4], frame=decode_frame(data))
            d = json.loads(data)
            if not isinstance(d, dict):
                raise ValueError("not a JSON object")
            if parts[-1] == "meta":
                return Event("meta", parts[2], parts[4], data=d)
            return Event("progress", parts[2], data=d)
        except (ValueError, IndexError, UnicodeDecodeError) as e:
            self._reject(key, e)
            return None

    def poll(self, limit: int = 10000) -> list[Event]:
        """Every event waiting now (liveliness, metas, progress, then frames), never blocking."""
        out: list[Event] = []
        for sub in (self._subs[3], self._subs[1], self._subs[2], self._subs[0]):
            for _ in range(limit):
                sample = sub.try_recv()
                if sample is None:
                    break
                ev = self._event(sample)
                if ev is not None:
                    out.append(ev)
        return out

    def close(self) -> None:
        """Undeclare the subscribers."""
        for s in self._subs:
            try:
                s.undeclare()
            except zenoh.ZError:  # the session is already closed
                pass


def fetch_geometry(session: zenoh.Session, robot_address: str,
                   timeout_s: float = 5.0) -> Geometry | None:
    """The geometry of ``robot_address`` from any server, or None if nobody has it."""
    for reply in session.get(geometry_key(chunk(robot_address)), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return decode_geometry(reply.ok.payload.to_bytes())
            except (ValueError, KeyError) as e:
                log.warning("bad geometry reply for %s: %s", robot_address, e)
    return None


def alive(session: zenoh.Session, prefix: str = "legbots/alive/**",
          timeout_s: float = 1.0) -> list[str]:
    """Liveliness keys present now under ``prefix``."""
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(prefix, timeout=timeout_s)
                  if r.ok is not None)
