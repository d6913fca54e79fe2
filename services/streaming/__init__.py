"""Live states over zenoh (zenoh's only home), one module per role.

- :mod:`~services.streaming.sessions`: the sessions every role opens (the hub listens,
  the others are its clients) and the endpoint rule.
- :mod:`~services.streaming.publish`: a worker's side: its evaluations' frames and meta,
  and the geometry of the robots it compiled.
- :mod:`~services.streaming.hub`: the run's side: the hub, the run's token, progress.
- :mod:`~services.streaming.subscribe`: a viewer's side: every event of a run, geometry.

The key space and the binary codecs live in :mod:`services.live_codecs` (no zenoh); they
and every role's names are re-exported here, so callers import ``services.streaming``.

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

from legbots_core.inputs import ENV_OPEN, is_loopback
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
from services.streaming.hub import RunStream, open_run_stream, progress_dict
from services.streaming.publish import (
    DEFAULT_MAX_WALL_HZ,
    DEFAULT_RATE_HZ,
    MATCHING_REFRESH_S,
    FramePublisher,
    GeometryServer,
    WorkerStream,
)
from services.streaming.sessions import (
    ENV_ENDPOINT,
    Session,
    client_config,
    endpoint,
    hub_config,
    open_client,
    open_hub,
)
from services.streaming.subscribe import Event, StreamSubscriber, alive, fetch_geometry

__all__ = [  # the codecs and keys are part of this package's interface too
    "DEFAULT_MAX_WALL_HZ", "DEFAULT_RATE_HZ", "ENV_ENDPOINT", "ENV_OPEN", "FRAME_HEADER",
    "FRAME_MAGIC", "FRAME_VERSION", "GEOMETRY_MAGIC", "GEOMETRY_VERSION", "MATCHING_REFRESH_S",
    "Event", "Frame", "FramePublisher", "Geometry", "GeometryServer", "RunStream", "Session",
    "StreamError", "StreamSubscriber", "WorkerStream", "alive", "chunk", "client_config",
    "decode_frame", "decode_geometry", "encode_frame", "encode_geometry", "endpoint",
    "eval_key", "fetch_geometry", "geometry_key", "hub_config", "is_loopback", "open_client",
    "open_hub", "open_run_stream", "progress_dict", "progress_key", "run_token",
    "worker_token",
]
