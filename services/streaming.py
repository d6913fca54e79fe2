"""Live states over zenoh (zenoh's only home): sessions, publishers, servers, subscribers.

The key space and the binary codecs live in :mod:`services.live_codecs` (no zenoh) and
are re-exported here.

Key space (every key under ``legbots/``; ``<run>`` and ``<eval>`` are plain chunks):

- ``legbots/runs/<run>/progress``: JSON per generation (and per evaluation).
- ``legbots/runs/<run>/evals/<eval>/meta``: JSON, the evaluation request, its robot
  address and link names; repeated every simulated second, then once more when done.
- ``legbots/runs/<run>/evals/<eval>/frame``: binary frames, see :data:`FRAME_HEADER`.
- ``legbots/geometry/<robot_address>``: a queryable that returns the robot's geometry
  (:func:`encode_geometry`), so a viewer that joins late can draw any robot.
- liveliness tokens ``legbots/alive/runs/<run>`` and ``legbots/alive/workers/<run>/<k>``.

Topology (docs/ecosystem.md §1): one hub listens (the ``legbots submit`` or ``legbots replay``
process, on ``tcp/127.0.0.1:7447`` by default); workers and viewers connect to it as
``mode: "client"`` (peer leaves of one hub cannot reach each other). Scouting is off.
Sessions are closed on every exit path: a callback queryable left open hangs the
interpreter at exit, so every class here has ``close()`` and is a context manager.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from legbots_core.experiment.model import DEFAULT_ENDPOINT
from legbots_core.inputs import ENV_OPEN, is_loopback, listen_refusal
from legbots_core.robot import CompiledRobot
from legbots_core.scores import OK_SCORE_BOUND
from services.evaluation import WorkerContext
from services.live_codecs import (
    FRAME_HEADER,
    FRAME_MAGIC,
    FRAME_VERSION,
    GEOMETRY_MAGIC,
    GEOMETRY_VERSION,
    Frame,
    Geometry,
    StreamError,
    chunk,
    decode_frame,
    decode_geometry,
    encode_frame,
    encode_geometry,
    eval_key,
    geometry_key,
    progress_key,
    run_token,
    worker_token,
)
from services.quantities import headline

log = logging.getLogger("legbots.streaming")

ENV_ENDPOINT = "LEGBOTS_ZENOH"
"""Environment variable overriding the endpoint of the experiment file."""
DEFAULT_RATE_HZ = 30.0
"""Frames per simulated second."""
DEFAULT_MAX_WALL_HZ = 60.0
"""At most this many frames per wall second from one publisher (a screen's refresh)."""


def endpoint(configured: str | None = None) -> str:
    """The endpoint: ``$LEGBOTS_ZENOH``, else ``configured``, else ``tcp/127.0.0.1:7447``."""
    return os.environ.get(ENV_ENDPOINT) or configured or DEFAULT_ENDPOINT


__all__ = [  # the codecs and keys are part of this module's interface too
    "ENV_OPEN", "FRAME_HEADER", "FRAME_MAGIC", "FRAME_VERSION", "GEOMETRY_MAGIC",
    "GEOMETRY_VERSION", "Event", "Frame", "FramePublisher", "Geometry", "GeometryServer",
    "RunStream", "StreamError", "StreamSubscriber", "WorkerStream", "alive", "chunk",
    "client_config", "decode_frame", "decode_geometry", "encode_frame", "encode_geometry",
    "endpoint", "eval_key", "fetch_geometry", "geometry_key", "hub_config", "is_loopback",
    "open_client", "open_hub", "open_run_stream", "progress_dict", "progress_key", "run_token",
    "worker_token",
]


# --- sessions -----------------------------------------------------------------------------

def _config(mode: str, listen: list[str], connect: list[str], lease_ms: int) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": mode, "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}}}))


def hub_config(ep: str) -> zenoh.Config:
    """A peer that listens on ``ep`` and connects nowhere (the hub)."""
    return _config("peer", [ep], [], 10000)


def client_config(ep: str, lease_ms: int = 3000) -> zenoh.Config:
    """A client of the hub at ``ep`` (a short lease: a hung client disappears in seconds)."""
    return _config("client", [], [ep], lease_ms)


def open_client(ep: str) -> zenoh.Session:
    """A client session to the hub at ``ep``.

    Raises:
        StreamError: nobody listens there (zenoh fails at once in client mode).
    """
    try:
        return zenoh.open(client_config(ep))
    except zenoh.ZError as e:
        raise StreamError(f"no zenoh hub at {ep}: {e}") from None


def open_hub(ep: str) -> tuple[zenoh.Session, str]:
    """Listen on ``ep``; if another hub already does, become its client.

    Returns:
        (session, role) with role ``"hub"`` or ``"client"``.

    Raises:
        StreamError: neither works (a bad endpoint), or ``ep`` is not on loopback
            and ``LEGBOTS_ZENOH_OPEN=1`` is not set (secure by default).
    """
    refusal = listen_refusal(ep)  # the rule `legbots validate` applies to [streaming]
    if refusal is not None:
        raise StreamError(f"refusing to listen on {refusal}")
    try:
        return zenoh.open(hub_config(ep)), "hub"
    except zenoh.ZError as e:
        if "in use" not in str(e):
            raise StreamError(f"cannot listen on {ep}: {e}") from None
    return open_client(ep), "client"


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

    def on_frame(self, t_s: float, poses: NDArray[np.float64]) -> None:
        """The simulation's frame callback (``legbots_core.sim.episode.FrameCallback``)."""
        pub = self._frame
        if pub is None or t_s + 1e-9 < self._next_t:
            return
        if self.rate_hz > 0:
            self._next_t = (math.floor(t_s * self.rate_hz + 1e-6) + 1) / self.rate_hz
        try:
            if not self._listening():
                self.skipped += 1
                self._next_meta = t_s  # send the meta as soon as someone matches
                return
            if self.max_wall_hz > 0:
                now = time.monotonic()
                if now < self._next_wall:
                    self.capped += 1
                    return
                period = 1.0 / self.max_wall_hz  # slots of this period; no burst after a pause
                late = now - self._next_wall
                self._next_wall = self._next_wall + period if late < period else now + period
            if t_s >= self._next_meta:
                self.update_meta(t_s=t_s)
                self._next_meta = t_s + self.meta_every_s
            elif self._next_meta == math.inf:
                self._next_meta = t_s + self.meta_every_s
            pub.put(encode_frame(self._seq, t_s, poses))
            self._seq += 1
            self.sent += 1
        except Exception as e:  # never disturb the simulation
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

    def __init__(self, session: zenoh.Session, lookup: Any) -> None:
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


# --- run and worker sides -----------------------------------------------------------------

def progress_dict(p: Any) -> dict[str, Any]:
    """JSON-native progress from a ``services.coordinator.Progress``."""
    d = {k: v for k, v in vars(p).items() if not k.startswith("_")}
    d["best_score"] = d["best_score"] if math.isfinite(d["best_score"]) else None
    d["evals_per_s"] = p.evals_per_s
    return d


class RunStream:
    """The coordinator's side: the hub session, the run's liveliness token, progress.

    Args:
        run: the run id.
        ep: the endpoint to listen on (or to connect to, when a hub is already there).
    """

    def __init__(self, run: str, ep: str) -> None:
        self.run, self.endpoint = chunk(run), ep
        self.session, self.role = open_hub(ep)
        try:
            self._token = self.session.liveliness().declare_token(run_token(run))
            self._pub = self.session.declare_publisher(
                progress_key(run), encoding=zenoh.Encoding.APPLICATION_JSON)
        except BaseException:
            self.session.close()
            raise
        self.history: list[tuple[int, float, float | None]] = []

    def progress(self, p: Any) -> None:
        """Publish the progress ``p`` (with the best's history, for late joiners: each
        entry [evaluations, best score, the best's distance mm or waypoints reached],
        the last None while the best is not ok)."""
        d = progress_dict(p)
        if d["best_score"] is not None and (not self.history
                                            or self.history[-1][1] != d["best_score"]):
            ok = d["best_score"] < OK_SCORE_BOUND
            value = headline(d.get("best_terms") or {})[2] if ok else None
            self.history.append((int(d["evaluations"]), float(d["best_score"]), value))
        d["history"] = self.history[-500:]
        try:
            self._pub.put(json.dumps(d, default=float))
        except Exception as e:  # the run goes on
            log.warning("progress not published: %s", e)

    def close(self) -> None:
        """Withdraw the token and close the session (idempotent)."""
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> RunStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class WorkerStream:
    """An evaluator's side: client session, worker token, geometry server, frames.

    Attributes:
        context: the worker context to evaluate with: it announces each evaluation's
            robot key and link names in the meta, and its compiled robots are what the
            geometry server serves.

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
        self.context = _StreamingContext(self, from_store=index == 0)
        try:
            self._token = self.session.liveliness().declare_token(worker_token(run, index))
            self.geometry = GeometryServer(self.session, self.context.compiled)
            self.frames = FramePublisher(self.session, run, rate_hz, max_wall_hz=max_wall_hz)
        except BaseException:
            self.session.close()
            raise
        self.index = index

    @contextmanager
    def evaluation(self, request: Mapping[str, Any]) -> Iterator[FramePublisher]:
        """Frames of one evaluation: ``with ws.evaluation(req) as fp: ... fp.end(record)``."""
        self.frames.begin(request["candidate_id"], {"request": dict(request),
                                                    "worker": self.index})
        try:
            yield self.frames
        finally:
            self.frames.end()

    def close(self) -> None:
        """Close the session (idempotent)."""
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> WorkerStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _StreamingContext(WorkerContext):
    """A worker context that tells the frame publisher which robot it compiled.

    Its geometry server answers with the robots it holds; one worker per run (``from_store``)
    also answers from the store, so that a late viewer can draw any robot without every
    worker reading and encoding it.
    """

    def __init__(self, stream: WorkerStream, from_store: bool) -> None:
        super().__init__()
        self._stream = stream
        self._from_store = from_store
        self._lock = threading.Lock()  # the geometry queryable reads from zenoh's threads

    def robot(self, name: str, values: Mapping[str, float]) -> tuple[CompiledRobot, str, bool]:
        with self._lock:
            robot, key, hit = super().robot(name, values)
        self._stream.frames.update_meta(robot_address=key, links=[ln.name for ln in robot.links])
        return robot, key, hit

    def compiled(self, address: str) -> CompiledRobot | None:
        """The robot of ``address`` if this worker holds it (or, ``from_store``, its store
        has it: read outside the lock, the store is thread-safe)."""
        with self._lock:
            held = self.held(address)
        if held is not None or not self._from_store:
            return held
        return self.stored(address)


# --- subscribers --------------------------------------------------------------------------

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


def alive(session: zenoh.Session, prefix: str = "legbots/alive/**",
          timeout_s: float = 1.0) -> list[str]:
    """Liveliness keys present now under ``prefix``."""
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(prefix, timeout=timeout_s)
                  if r.ok is not None)


def open_run_stream(enabled: bool, run: str, configured: str | None,
                    override: str | None = None) -> RunStream | None:
    """The run's stream for ``legbots submit``, or None (disabled, or the endpoint is unusable).

    Args:
        enabled: the experiment's ``[streaming] enabled``.
        run: the run id.
        configured: the experiment's ``[streaming] endpoint``.
        override: the command line's endpoint (wins over the environment and the file).
    """
    if not enabled and override is None:
        return None
    ep = override or endpoint(configured)
    try:
        return RunStream(run, ep)
    except StreamError as e:
        log.warning("live streaming off: %s", e)
        return None
