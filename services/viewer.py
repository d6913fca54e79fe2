"""``legbots view``: a web 3D viewer (viser) of the live evaluations of runs.

The viewer is a zenoh client of the run's hub (services.streaming). It draws the
ground, the robot of the evaluation it follows with its real meshes (printed parts
magenta, bought servos dark grey), and the run progress (best score over
evaluations) beside the scene. It follows the newest live evaluation, or the one
picked in the ``evaluation`` list. The geometry of a robot comes from the workers'
queryable by robot key; when no worker holds it any more, the viewer compiles the
robot itself from the evaluation's meta (robot id and values), so a viewer that
joins late can draw any robot.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot
import zenoh

from components import corpus
from services import streaming as st

log = logging.getLogger("legbots.viewer")

PART_RGB = (230, 30, 200)
"""Printed parts: a magenta no other scene element uses (the browser test counts it)."""
MODEL_RGB = (50, 50, 60)
"""Bought models (XL-320 servos)."""
FOLLOW = "follow newest"


@dataclass
class ViewState:
    """What the viewer knows about the stream.

    Attributes:
        metas: evaluation id -> its latest meta.
        last_frame: evaluation id -> (wall time received, frame).
        progress: run -> latest progress.
        alive: liveliness keys present.
    """

    metas: dict[str, dict[str, Any]] = field(default_factory=dict)
    last_frame: dict[str, tuple[float, st.Frame]] = field(default_factory=dict)
    progress: dict[str, dict[str, Any]] = field(default_factory=dict)
    alive: set[str] = field(default_factory=set)

    def apply(self, ev: st.Event, now: float) -> None:
        """Fold one event into the state."""
        if ev.kind == "frame" and ev.frame is not None:
            self.last_frame[ev.ev] = (now, ev.frame)
        elif ev.kind == "meta":
            self.metas[ev.ev] = dict(ev.data)
        elif ev.kind == "progress":
            self.progress[ev.run] = dict(ev.data)
        elif ev.kind == "alive":
            (self.alive.add if ev.data["alive"] else self.alive.discard)(str(ev.data["key"]))

    def newest(self, current: str | None, now: float, stale_s: float = 1.0) -> str | None:
        """Keep ``current`` while it gets frames, else the evaluation with the newest frame."""
        if current in self.last_frame and now - self.last_frame[current][0] < stale_s:
            return current
        if not self.last_frame:
            return current
        return max(self.last_frame, key=lambda k: self.last_frame[k][0])


def compile_geometry(meta: dict[str, Any]) -> st.Geometry:
    """The geometry of an evaluation's robot, compiled here from its meta's request."""
    req = meta["request"]
    return st.decode_geometry(st.encode_geometry(corpus.compile(corpus.load(req["robot"]),
                                                                req["robot_values"])))


def _quat_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """Scalar-first unit quaternion of a (3, 3) rotation."""
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return float(w), float(x), float(y), float(z)


class Viewer:
    """The viser server, the scene and the zenoh client feeding them.

    Args:
        ep: the hub's endpoint.
        run: the run to show, or ``*`` for any.
        port: HTTP port on 127.0.0.1.
    """

    def __init__(self, ep: str, run: str = "*", port: int = 8080) -> None:
        self.ep, self.run = ep, run
        self.server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        self.state = ViewState()
        self.shown: str | None = None
        self.robot_address: str | None = None
        self.links: list[Any] = []
        self.meshes: list[Any] = []
        self.geometries: dict[str, st.Geometry | None] = {}  # None: being fetched
        self.failed: dict[str, float] = {}  # robot key -> when its geometry last failed
        self.frames_drawn = 0
        sc, gui = self.server.scene, self.server.gui
        sc.set_up_direction("+z")
        sc.add_grid("/ground", width=4.0, height=4.0, cell_size=0.1, section_size=0.5)
        self.server.initial_camera.position = (0.45, -0.55, 0.35)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.03)
        self.status = gui.add_markdown("connecting...")
        self.pick = gui.add_dropdown("evaluation", (FOLLOW,), initial_value=FOLLOW)
        self.sim_time = gui.add_number("sim time (s)", initial_value=0.0, disabled=True)
        self.plot = gui.add_uplot(
            data=(np.zeros(1), np.zeros(1)),
            series=(uplot.Series(label="evaluations"),
                    uplot.Series(label="best score", stroke="#c0189f", width=2)),
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
            title="best score", aspect=1.4)

    # --- geometry ---------------------------------------------------------------------

    def _fetch(self, session: zenoh.Session, key: str, meta: dict[str, Any]) -> None:
        try:
            geo = st.fetch_geometry(session, key, 3.0)
            if geo is None:
                geo = compile_geometry(meta)
            self.geometries[key] = geo
        except Exception as e:  # shown as missing, tried again a few seconds later
            log.warning("no geometry for robot %s: %s", key, e)
            self.failed[key] = time.monotonic()
            self.geometries.pop(key, None)

    def _draw(self, key: str, geo: st.Geometry) -> None:
        for h in self.meshes + self.links:
            h.remove()
        self.meshes, self.links = [], []
        sc = self.server.scene
        for i, (_, visuals) in enumerate(geo.links):
            self.links.append(sc.add_frame(f"/robot/l{i}", show_axes=False))
            for j, (mesh, pose_mm, kind) in enumerate(visuals):
                v, f = geo.meshes[mesh]
                v_m = (v.astype(np.float64) @ pose_mm[:3, :3].T + pose_mm[:3, 3]) / 1000.0
                self.meshes.append(sc.add_mesh_simple(
                    f"/robot/l{i}/v{j}", v_m.astype(np.float32), f.astype(np.int32),
                    color=PART_RGB if kind == "part" else MODEL_RGB))
        self.robot_address = key

    # --- the loop ---------------------------------------------------------------------

    def _step(self, session: zenoh.Session, sub: st.StreamSubscriber) -> None:
        now = time.monotonic()
        for ev in sub.poll():
            self.state.apply(ev, now)
        picked = self.pick.value
        options = (FOLLOW, *sorted(self.state.last_frame)[-50:])
        if tuple(self.pick.options) != options:
            self.pick.options = options
            self.pick.value = picked if picked in options else FOLLOW
        self.shown = (self.state.newest(self.shown, now) if picked == FOLLOW else picked)
        self._progress()
        if self.shown is None or self.shown not in self.state.last_frame:
            return
        meta = self.state.metas.get(self.shown, {})
        key = meta.get("robot_address")
        if key is None:
            return
        if key not in self.geometries and now - self.failed.get(key, -math.inf) > 5.0:
            self.geometries[key] = None
            threading.Thread(target=self._fetch, args=(session, key, meta), daemon=True).start()
        geo = self.geometries.get(key)
        if geo is None:
            return
        if self.robot_address != key:
            self._draw(key, geo)
        _, frame = self.state.last_frame[self.shown]
        if frame.poses.shape[0] != len(self.links):
            return
        with self.server.atomic():
            for h, p in zip(self.links, frame.poses, strict=True):
                h.position = (float(p[0]), float(p[1]), float(p[2]))
                h.wxyz = (float(p[6]), float(p[3]), float(p[4]), float(p[5]))
            self.sim_time.value = round(frame.t_s, 2)
        self.frames_drawn += 1

    def _progress(self) -> None:
        runs = [r for r in self.state.progress if self.run in ("*", r)]
        lines = []
        for r in runs:
            p = self.state.progress[r]
            alive = st.run_token(r) in self.state.alive
            best = p.get("best_score")
            lines.append(f"**{r}** ({'live' if alive else 'ended'}): generation "
                         f"{p.get('generation')}, {p.get('evaluations')} evaluations, best "
                         f"{'—' if best is None else f'{best:.4g}'}")
        lines.append(f"showing: `{self.shown or 'waiting for frames'}`")
        text = "\n\n".join(lines)
        if self.status.content != text:
            self.status.content = text
        if runs:
            hist = self.state.progress[runs[-1]].get("history") or []
            if len(hist) >= 1 and len(hist) != len(self.plot.data[0]):
                h = np.asarray(hist, dtype=np.float64).reshape(-1, 2)
                self.plot.data = (h[:, 0], h[:, 1])

    def serve(self, stop: threading.Event | None = None, hz: float = 60.0) -> None:
        """Run until ``stop`` is set (or Ctrl-C); connects (and reconnects) to the hub."""
        stop = stop or threading.Event()
        try:
            while not stop.is_set():
                try:
                    session = st.open_client(self.ep)
                except st.StreamError:
                    self.status.content = f"waiting for a run at `{self.ep}`..."
                    stop.wait(1.0)
                    continue
                try:
                    sub = st.StreamSubscriber(session, self.run, frames=16)
                    try:
                        while not stop.is_set():
                            self._step(session, sub)
                            stop.wait(1.0 / hz)
                    finally:
                        sub.close()
                finally:
                    session.close()
        finally:
            self.server.stop()
