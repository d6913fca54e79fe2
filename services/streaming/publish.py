"""The worker's side: its client session and token, its evaluations' frames, geometry.

An evaluator publishes ``legbots/runs/<run>/evals/<eval>/{meta,frame}`` for each
evaluation (nothing is encoded while nobody subscribes) and answers geometry queries
``legbots/geometry/<robot_address>`` for the robots it compiled, so that a viewer that
joins late can draw them.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from legbots_core.robot import CompiledRobot
from services.evaluation import WorkerContext
from services.live_codecs import (
    chunk,
    encode_frame,
    encode_geometry,
    eval_key,
    geometry_key,
    worker_token,
)
from services.streaming.sessions import SessionOwner, open_client

log = logging.getLogger("legbots.streaming")

DEFAULT_RATE_HZ = 30.0
"""Frames per simulated second."""
DEFAULT_MAX_WALL_HZ = 60.0
"""At most this many frames per wall second from one publisher (a screen's refresh)."""

MATCHING_REFRESH_S = 0.2
"""How often (wall s) a publisher asks zenoh whether a subscriber matches: a viewer that
joins gets frames within this delay."""


class FramePublisher:
    """Publishes the frames of one worker's evaluations, rate-limited and non-blocking.

    Nothing is encoded or sent while no subscriber matches (publisher matching
    status); puts use congestion control DROP, so a slow network drops frames
    instead of slowing the simulation; an error while publishing is logged, never raised.

    Args:
        session: an open zenoh session (not closed here).
        run: the run id.
        rate_hz: frames per simulated second (0: every control tick).
        max_wall_hz: at most this many frames per wall second (0: no cap): the
            simulation runs several times faster than real time, and frames beyond a
            screen's refresh are never seen but cost every process on their way.
        meta_every_s: the meta is repeated this often (simulated s) for late joiners.
    """

    def __init__(self, session: zenoh.Session, run: str, rate_hz: float = DEFAULT_RATE_HZ,
                 meta_every_s: float = 1.0, max_wall_hz: float = DEFAULT_MAX_WALL_HZ) -> None:
        self.session, self.run = session, chunk(run)
        self.rate_hz, self.meta_every_s, self.max_wall_hz = rate_hz, meta_every_s, max_wall_hz
        self.sent = self.skipped = self.errors = self.capped = 0
        self._next_wall = -math.inf
        self._frame: Any = None
        self._meta_pub: Any = None
        self._matching, self._matching_at = False, -math.inf
        self.meta: dict[str, Any] = {}

    def begin(self, ev: str, meta: Mapping[str, Any]) -> None:
        """Start evaluation ``ev`` (declares its publishers, sends its meta)."""
        self.end()
        self.meta = {"run": self.run, "eval": chunk(ev), "state": "running", **meta}
        self._frame = self.session.declare_publisher(
            eval_key(self.run, ev, "frame"), encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
            congestion_control=zenoh.CongestionControl.DROP)
        self._meta_pub = self.session.declare_publisher(
            eval_key(self.run, ev, "meta"), encoding=zenoh.Encoding.APPLICATION_JSON)
        self._seq, self._next_t, self._next_meta = 0, 0.0, math.inf
        self._matching_at = self._next_wall = -math.inf
        self.update_meta()

    def _listening(self) -> bool:
        """Whether a subscriber matches the frames, asked of zenoh at most every
        :data:`MATCHING_REFRESH_S` (the query costs more than encoding a frame)."""
        now = time.monotonic()
        if now - self._matching_at >= MATCHING_REFRESH_S:
            self._matching = bool(self._frame.matching_status.matching)
            self._matching_at = now
        return self._matching

    def update_meta(self, **fields: Any) -> None:
        """Merge ``fields`` into the meta and send it (when someone listens)."""
        self.meta.update(fields)
        if self._meta_pub is not None and self._meta_pub.matching_status.matching:
            self._meta_pub.put(json.dumps(self.meta, default=float))

    def due(self, t_s: float) -> bool:
        """Whether the frame at sim time ``t_s`` goes out: all that :meth:`on_frame` decides
        before it needs the poses (the rate, a matching subscriber, the wall cap, the meta
        repeated for late joiners). True: pass the poses to :meth:`send` now.

        A simulation asks this first (``frame_due``) and reads the link poses only for
        the frames sent: about 40 µs a control tick, 1.1 % of a default r01 walk, that
        every evaluation paid while nobody watched (docs/sim-speed.md, End to end).
        """
        if self._frame is None or t_s + 1e-9 < self._next_t:
            return False
        if self.rate_hz > 0:
            self._next_t = (math.floor(t_s * self.rate_hz + 1e-6) + 1) / self.rate_hz
        try:
            if not self._listening():
                self.skipped += 1
                self._next_meta = t_s  # send the meta as soon as someone matches
                return False
            if self.max_wall_hz > 0:
                now = time.monotonic()
                if now < self._next_wall:
                    self.capped += 1
                    return False
                period = 1.0 / self.max_wall_hz  # slots of this period; no burst after a pause
                late = now - self._next_wall
                self._next_wall = self._next_wall + period if late < period else now + period
            if t_s >= self._next_meta:
                self.update_meta(t_s=t_s)
                self._next_meta = t_s + self.meta_every_s
            elif self._next_meta == math.inf:
                self._next_meta = t_s + self.meta_every_s
        except Exception as e:  # never disturb the simulation
            self._failed(e)
            return False
        return True

    def send(self, t_s: float, poses: NDArray[np.float64]) -> None:
        """Publish the frame that :meth:`due` let through."""
        pub = self._frame
        if pub is None:
            return
        try:
            pub.put(encode_frame(self._seq, t_s, poses))
            self._seq += 1
            self.sent += 1
        except Exception as e:  # never disturb the simulation
            self._failed(e)

    def on_frame(self, t_s: float, poses: NDArray[np.float64]) -> None:
        """The simulation's frame callback (``legbots_core.sim.episode.FrameCallback``):
        :meth:`due`, then :meth:`send`."""
        if self.due(t_s):
            self.send(t_s, poses)

    def _failed(self, e: Exception) -> None:
        self.errors += 1
        if self.errors <= 3:
            log.warning("frame not published: %s", e)

    def end(self, result: Mapping[str, Any] | None = None) -> None:
        """Finish the current evaluation (its final meta carries ``result``)."""
        if self._frame is None:
            return
        try:
            if result is not None:
                self.update_meta(state="done", **dict(result))
        finally:
            self._frame.undeclare()
            self._meta_pub.undeclare()
            self._frame = self._meta_pub = None


class GeometryServer:
    """A queryable on ``legbots/geometry/*`` answering from ``lookup(robot_address)``.

    Args:
        session: an open session (close it, or :meth:`close` this, before exit).
        lookup: robot key -> compiled robot, or None when unknown here.
    """

    def __init__(self, session: zenoh.Session,
                 lookup: Callable[[str], CompiledRobot | None]) -> None:
        self.lookup = lookup
        self._cache: dict[str, bytes] = {}
        self.served = 0
        self._q = session.declare_queryable(geometry_key("*"), self._on_query, complete=False)

    def _on_query(self, query: Any) -> None:
        key = str(query.key_expr).rsplit("/", 1)[-1]
        try:
            data = self._cache.get(key)
            if data is None:
                robot = self.lookup(key)
                if robot is None:
                    return  # another server may know it
                data = encode_geometry(robot)
                if len(self._cache) >= 8:
                    self._cache.pop(next(iter(self._cache)))
                self._cache[key] = data
            query.reply(geometry_key(key), data, encoding="application/x-legbots-geometry")
            self.served += 1
        except Exception as e:  # a bad query must not kill the worker
            log.warning("geometry query %s failed: %s", key, e)

    def close(self) -> None:
        """Undeclare the queryable."""
        self._q.undeclare()


class WorkerStream(SessionOwner):
    """An evaluator's side: client session, worker token, geometry server, frames.

    Attributes:
        context: the worker context to evaluate with. Each robot it returns is announced
            (its address and link names go into the current evaluation's meta) and
            kept for the geometry server; one worker per run (index 0) also serves any
            robot of the store, so that a late viewer can draw any robot without every
            worker reading and encoding it.

    Args:
        ep: the hub's endpoint.
        run: the run id.
        index: the worker's index.
        rate_hz: frames per simulated second.
        max_wall_hz: at most this many frames per wall second (0: no cap).

    Raises:
        StreamError: no hub at ``ep``.
    """

    def __init__(self, ep: str, run: str, index: int, rate_hz: float = DEFAULT_RATE_HZ,
                 max_wall_hz: float = DEFAULT_MAX_WALL_HZ) -> None:
        self.session = open_client(ep)
        self._from_store = index == 0
        self._lock = threading.Lock()  # the geometry queryable reads from zenoh's threads
        self._held: OrderedDict[str, CompiledRobot] = OrderedDict()  # address -> robot
        self.context = WorkerContext(on_robot=self._announce)
        try:
            self._token = self.session.liveliness().declare_token(worker_token(run, index))
            self.geometry = GeometryServer(self.session, self.compiled)
            self.frames = FramePublisher(self.session, run, rate_hz, max_wall_hz=max_wall_hz)
        except BaseException:
            self.session.close()
            raise
        self.index = index

    def _announce(self, robot: CompiledRobot, address: str) -> None:
        """The context's ``on_robot``: keep the robot for the geometry server (as many as
        the context keeps, the least recently used dropped) and name it in the meta."""
        with self._lock:
            self._held[address] = robot
            self._held.move_to_end(address)
            while len(self._held) > self.context.max_robots:
                self._held.popitem(last=False)
        self.frames.update_meta(robot_address=address, links=[ln.name for ln in robot.links])

    def compiled(self, address: str) -> CompiledRobot | None:
        """The robot of ``address`` if this worker evaluated it (or, for worker 0, its
        store has it: read outside the lock, the store is thread-safe)."""
        with self._lock:
            held = self._held.get(address)
        if held is not None or not self._from_store:
            return held
        return self.context.stored(address)

    @contextmanager
    def evaluation(self, request: Mapping[str, Any]) -> Iterator[FramePublisher]:
        """Frames of one evaluation: ``with ws.evaluation(req) as fp: ... fp.end(record)``."""
        self.frames.begin(request["candidate_id"], {"request": dict(request),
                                                    "worker": self.index})
        try:
            yield self.frames
        finally:
            self.frames.end()

