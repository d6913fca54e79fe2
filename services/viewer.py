"""``legbots view``: a web 3D viewer (viser) of the live evaluations of runs.

The viewer is a zenoh client of the run's hub (services.streaming). It draws the
ground, the robot of the evaluation it follows with its real meshes (printed parts
magenta, bought servos dark grey), and the run progress (best score over
evaluations) beside the scene. By default it follows the run's **current best**
evaluation: the progress names the best candidate and its request, and the viewer
re-simulates it (evaluations are deterministic: the replay's score is checked
against the run's) and plays it in a loop at real time, switching whenever a
better one is found; until there is a best it shows the newest live evaluation.
``follow newest`` shows the newest live evaluation; any live evaluation can be
picked from the list. The geometry of a robot comes from the workers' queryable
by robot address; when no worker has it, the viewer compiles the robot itself
from the evaluation's meta (robot id and values), so a viewer that joins late can
draw any robot.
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

from legbots_core.sim.episode import simulate, task
from services import streaming as st
from services.evaluation import EvalRequest, WorkerContext, sim_settings

log = logging.getLogger("legbots.viewer")

PART_RGB = (230, 30, 200)
"""Printed parts: a magenta no other scene element uses (the browser test counts it)."""
MODEL_RGB = (50, 50, 60)
"""Bought models (XL-320 servos)."""
FOLLOW_BEST = "follow best"
FOLLOW_NEWEST = "follow newest"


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


@dataclass(frozen=True)
class Replay:
    """The run's best evaluation, re-simulated here.

    Attributes:
        run: its run.
        candidate: its candidate id.
        score: the replay's score.
        expected: the run's best score (equal when the replay is faithful).
        address: its robot's address (the geometry's key).
        times: (n,) simulated times of the frames, s.
        poses: (n, links, 7) link poses (x, y, z m, qx, qy, qz, qw).
        geometry: its robot's geometry.
        started: monotonic time its loop started.
    """

    run: str
    candidate: str
    score: float
    expected: float | None
    address: str
    times: np.ndarray
    poses: np.ndarray
    geometry: st.Geometry
    started: float

    def at(self, now: float) -> tuple[float, np.ndarray]:
        """The (sim time, poses) shown at monotonic time ``now``: the last frame at or
        before the loop's time (half a second of rest between laps)."""
        t = (now - self.started) % (float(self.times[-1]) + 0.5)
        k = max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)
        return float(self.times[k]), self.poses[k]


class Compiler:
    """Compiles robots and replays evaluations in the viewer (through the store ``store``,
    a root; None: ``LEGBOTS_STORE`` or the default)."""

    def __init__(self, store: str | None = None) -> None:
        self.ctx = WorkerContext(store)
        self._lock = threading.Lock()

    def geometry(self, meta: dict[str, Any]) -> st.Geometry:
        """The geometry of an evaluation's robot, compiled here from its meta's request."""
        req = meta["request"]
        with self._lock:
            robot, _, _ = self.ctx.robot(req["robot"], req["robot_values"])
        return st.decode_geometry(st.encode_geometry(robot))

    def replay(self, run: str, progress: dict[str, Any]) -> Replay:
        """Re-simulate the best evaluation named by ``progress``."""
        req = EvalRequest.from_dict(progress["best_request"])
        times: list[float] = []
        poses: list[np.ndarray] = []

        def on_frame(t_s: float, p: np.ndarray) -> None:
            times.append(t_s)
            poses.append(p.astype(np.float32))

        with self._lock:
            robot, address, _ = self.ctx.robot(req.robot, req.robot_values)
            res = simulate(robot, req.gait_values, task(req.task, req.duration_s),
                           sim_settings(req.simulation), seed=req.seed, on_frame=on_frame)
        geo = st.decode_geometry(st.encode_geometry(robot))
        if not times:
            raise st.StreamError(f"the replay of {req.candidate_id} produced no frame")
        return Replay(run, req.candidate_id, float(res.score), progress.get("best_score"),
                      address, np.asarray(times), np.stack(poses), geo, time.monotonic())


def _quat_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """Scalar-first unit quaternion of a (3, 3) rotation."""
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return float(w), float(x), float(y), float(z)


def _fmt(x: Any) -> str:
    return "—" if not isinstance(x, int | float) or not math.isfinite(x) else f"{x:.5g}"


class Viewer:
    """The viser server, the scene and the zenoh client feeding them.

    Args:
        ep: the hub's endpoint.
        run: the run to show, or ``*`` for any.
        port: HTTP port on 127.0.0.1 (taken: viser takes the next free one; the
            server's ``get_port()`` says which).
        store: the store robots are compiled and replayed through (None: the default).
    """

    def __init__(self, ep: str, run: str = "*", port: int = 8080,
                 store: str | None = None) -> None:
        self.ep, self.run = ep, run
        self.server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        self.state = ViewState()
        self.shown: str | None = None
        self.robot_address: str | None = None
        self.links: list[Any] = []
        self.meshes: list[Any] = []
        self.geometries: dict[str, st.Geometry | None] = {}  # None: being fetched
        self.failed: dict[str, float] = {}  # robot address -> when its geometry last failed
        self.frames_drawn = 0
        self.compiler = Compiler(store)
        self.best: Replay | None = None
        self.replaying: str | None = None  # the candidate being re-simulated
        self.replay_failed: set[tuple[str, str]] = set()  # (run, candidate)
        sc, gui = self.server.scene, self.server.gui
        sc.set_up_direction("+z")
        sc.add_grid("/ground", width=4.0, height=4.0, cell_size=0.1, section_size=0.5)
        self.server.initial_camera.position = (0.45, -0.55, 0.35)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.03)
        self.status = gui.add_markdown("connecting...")
        self.pick = gui.add_dropdown("evaluation", (FOLLOW_BEST, FOLLOW_NEWEST),
                                     initial_value=FOLLOW_BEST)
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
                geo = self.compiler.geometry(meta)
            self.geometries[key] = geo
        except Exception as e:  # shown as missing, tried again a few seconds later
            log.warning("no geometry for robot %s: %s", key, e)
            self.failed[key] = time.monotonic()
            if self.geometries.get(key) is None:  # still ours to clear (not filled meanwhile)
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

    def _want_best(self) -> None:
        """Start re-simulating the run's best when the progress names a new one."""
        runs = [r for r, p in self.state.progress.items()
                if self.run in ("*", r) and p.get("best_request")]
        if not runs or self.replaying is not None:
            return
        run = runs[-1]
        p = self.state.progress[run]
        cand = str(p.get("best_candidate", ""))
        if (run, cand) in self.replay_failed or (self.best is not None
                                          and (self.best.run, self.best.candidate) == (run, cand)):
            return
        self.replaying = cand
        threading.Thread(target=self._replay, args=(run, dict(p)), daemon=True).start()

    def _replay(self, run: str, progress: dict[str, Any]) -> None:
        cand = str(progress.get("best_candidate", ""))
        try:
            self.best = self.compiler.replay(run, progress)  # one assignment: atomic
        except Exception as e:  # shown as the newest live evaluation instead
            log.warning("cannot replay the best evaluation %s: %s", cand, e)
            self.replay_failed.add((run, cand))
        finally:
            self.replaying = None

    def _pose(self, key: str, geo: st.Geometry | None, poses: np.ndarray, t_s: float) -> None:
        """Draw the robot of ``key`` with ``geo`` (None: not known yet) at ``poses``."""
        if geo is None:
            return
        if self.robot_address != key:
            self._draw(key, geo)
        if poses.shape[0] != len(self.links):
            return
        with self.server.atomic():
            for h, p in zip(self.links, poses, strict=True):
                h.position = (float(p[0]), float(p[1]), float(p[2]))
                h.wxyz = (float(p[6]), float(p[3]), float(p[4]), float(p[5]))
            self.sim_time.value = round(t_s, 2)  # type: ignore[misc]  # viser: settable
        self.frames_drawn += 1

    def _step(self, session: zenoh.Session, sub: st.StreamSubscriber) -> None:
        now = time.monotonic()
        for ev in sub.poll():
            self.state.apply(ev, now)
        picked = self.pick.value
        options = (FOLLOW_BEST, FOLLOW_NEWEST, *sorted(self.state.last_frame)[-50:])
        if tuple(self.pick.options) != options:
            self.pick.options = options
            self.pick.value = picked if picked in options else FOLLOW_BEST  # type: ignore[misc]
        if picked == FOLLOW_BEST:  # re-simulate only for a user who follows the best
            self._want_best()
        best = self.best if picked == FOLLOW_BEST else None
        if best is not None:
            self.shown = f"best {best.candidate}"
            self._progress()
            t_s, poses = best.at(now)
            self._pose(best.address, best.geometry, poses, t_s)
            return
        live = self.shown if self.shown in self.state.last_frame else None
        self.shown = (self.state.newest(live, now)
                      if picked in (FOLLOW_BEST, FOLLOW_NEWEST) else picked)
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
        _, frame = self.state.last_frame[self.shown]
        self._pose(key, self.geometries.get(key), frame.poses, frame.t_s)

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
        b = self.best
        if b is not None and self.shown == f"best {b.candidate}":
            same = b.expected is not None and b.score == b.expected
            lines.append(f"replayed here: score {b.score:.5g}"
                         + (" (the run's, exactly)" if same else
                            f" (the run reported {_fmt(b.expected)})"))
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
