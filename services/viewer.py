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

The camera follows the robot's base (``camera follows the robot``, on by default),
keeping the distance and angle the user gave it, and the ground grid moves with the
robot in whole sections so that it stays under it. A replayed best can be paused,
scrubbed (``time``) and played slower or faster (``speed``); a live evaluation can be
paused. The chart plots every run the hub serves: the best's distance (mm; waypoints
reached for checkpoints) or its score on a log scale against evaluations.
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

from legbots_core.scores import OK_SCORE_BOUND
from services import streaming as st
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
from services.quantities import headline, physical

log = logging.getLogger("legbots.viewer")

PART_RGB = (230, 30, 200)
"""Printed parts: a magenta no other scene element uses (the browser test counts it)."""
MODEL_RGB = (50, 50, 60)
"""Bought models (XL-320 servos)."""
FOLLOW_BEST = "follow best"
FOLLOW_NEWEST = "follow newest"
CHART_QUANTITY = "best: distance (mm) or waypoints"
CHART_SCORE = "best: score (log)"
SPEEDS = ("0.1", "0.25", "0.5", "1", "2", "4")
"""Playback speeds of a replay, × real time."""
CAMERA_OFFSET_M = np.array([0.45, -0.55, 0.32])
"""Where a new browser's camera sits relative to the point it looks at, m."""
FRAMING_S = 3.0
"""For this long after a browser connects its camera is put on the robot at every frame."""
GRID_M = 4.0
SECTION_M = 0.5
RUN_COLOURS = ("#c0189f", "#2a9d8f", "#e76f51", "#264653", "#e9c46a", "#8d99ae", "#6a4c93",
               "#1982c4")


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

    @property
    def duration_s(self) -> float:
        """Simulated length of the replay, s."""
        return float(self.times[-1])

    def frame(self, t_s: float) -> tuple[float, np.ndarray]:
        """The (sim time, poses) of the last frame at or before ``t_s``."""
        k = max(int(np.searchsorted(self.times, t_s, side="right")) - 1, 0)
        return float(self.times[k]), self.poses[k]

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

        with self._lock:  # the workers' evaluation path: the run's score, bit for bit
            rec = evaluate_request(req, self.ctx, on_frame)
            robot = self.ctx.compiled(rec.robot_address) if rec.robot_address else None
        if robot is None or not times:
            raise st.StreamError(f"the replay of {req.candidate_id} produced no frame"
                                 + (f": {rec.error}" if rec.error else ""))
        geo = st.decode_geometry(st.encode_geometry(robot))
        return Replay(run, req.candidate_id, float(rec.score), progress.get("best_score"),
                      rec.robot_address or "", np.asarray(times), np.stack(poses), geo,
                      time.monotonic())


def _quat_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """Scalar-first unit quaternion of a (3, 3) rotation."""
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return float(w), float(x), float(y), float(z)


def _fmt(x: Any) -> str:
    return "—" if not isinstance(x, int | float) or not math.isfinite(x) else f"{x:.5g}"



def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    """A (3,) array as the (x, y, z) tuple viser's camera takes."""
    return (float(v[0]), float(v[1]), float(v[2]))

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
        self.grid = sc.add_grid("/ground", width=GRID_M, height=GRID_M, cell_size=0.1,
                                section_size=SECTION_M)
        start = np.array([0.0, 0.0, 0.03])  # the robot's base at the start, m
        self.server.initial_camera.position = _xyz(start + CAMERA_OFFSET_M)
        self.server.initial_camera.look_at = _xyz(start)
        self.camera_target: tuple[float, float, float] | None = None  # the base followed
        self._framed: dict[int, float] = {}  # client -> when its camera was first framed
        self.status = gui.add_markdown("connecting...")
        self.pick = gui.add_dropdown("evaluation", (FOLLOW_BEST, FOLLOW_NEWEST),
                                     initial_value=FOLLOW_BEST)
        self.follow = gui.add_checkbox("camera follows the robot", True)
        self.paused = gui.add_checkbox("pause", False)
        self.scrub = gui.add_slider("time (s)", 0.0, 6.0, 0.02, 0.0,
                                    hint="scrub the replayed best")
        self.speed = gui.add_dropdown("speed (× real time)", SPEEDS, initial_value="1")
        self.sim_time = gui.add_number("sim time (s)", initial_value=0.0, step=0.01,
                                       disabled=True)
        self.play_t = 0.0  # the replay's clock, simulated s
        self._tick: float | None = None
        self._scrub_to: float | None = None  # where the user asked the replay to go
        # only the user writes the slider: a value the server wrote comes back from the
        # browser as if the user had moved it (docs/ecosystem.md §7)
        self.scrub.on_update(lambda event: self.scrub_to(float(event.target.value)))
        self.chart = gui.add_dropdown("chart", (CHART_QUANTITY, CHART_SCORE),
                                      initial_value=CHART_QUANTITY)
        self._chart_key: tuple[Any, ...] = ()
        self.plot = gui.add_uplot(
            data=(np.zeros(1), np.zeros(1)),
            series=(uplot.Series(label="evaluations"),
                    uplot.Series(label="best", stroke=RUN_COLOURS[0], width=2)),
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
            axes=(uplot.Axis(label="evaluations"), uplot.Axis(label="best")),
            title="best so far", aspect=1.4)

    # --- geometry ---------------------------------------------------------------------

    def _fetch(self, session: st.Session, key: str, meta: dict[str, Any]) -> None:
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
            self._follow(poses[0, :3])
        self.frames_drawn += 1

    def scrub_to(self, t_s: float) -> None:
        """Take the replay to simulated time ``t_s`` (the time slider's callback)."""
        self._scrub_to = t_s

    def _clock(self, best: Replay, now: float) -> float:
        """Advance the replay's clock (paused, scrubbed, at the chosen speed); returns it."""
        period = best.duration_s + 0.5  # half a second of rest between laps
        if abs(self.scrub.max - round(best.duration_s, 2)) > 1e-9:
            self.scrub.max = round(best.duration_s, 2)
        if self._scrub_to is not None:
            self.play_t, self._scrub_to = min(self._scrub_to, best.duration_s), None
        elif self._tick is not None and not self.paused.value:
            self.play_t = (self.play_t + (now - self._tick) * float(self.speed.value)) % period
        self._tick = now
        return self.play_t

    def _follow(self, base: np.ndarray) -> None:
        """Keep the camera on the robot's base (same offset) and the ground under it."""
        if not self.follow.value or not np.all(np.isfinite(base)):
            return
        target = (float(base[0]), float(base[1]), float(base[2]))
        g = self.grid.position
        snap = (round(target[0] / SECTION_M) * SECTION_M, round(target[1] / SECTION_M)
                * SECTION_M, 0.0)
        if (float(g[0]), float(g[1])) != snap[:2]:
            self.grid.position = snap
        prev = self.camera_target
        self.camera_target = target
        now = time.monotonic()
        framing = [c for c, t in self._framed.items() if now - t < FRAMING_S]
        if prev is not None and not framing and set(self.server.get_clients()) <= set(
                self._framed) and max(abs(a - b) for a, b in zip(prev, target,
                                                                   strict=True)) < 1e-3:
            return
        for cid, client in self.server.get_clients().items():
            cam = client.camera  # its position moves its look_at along (docs/ecosystem.md §7)
            if cam.update_timestamp == 0.0:  # the browser has not told its camera yet
                continue
            if now - self._framed.setdefault(cid, now) < FRAMING_S:
                # a new browser: the initial view, on the robot, again and again for a
                # moment (a browser still setting up its scene drops what it is sent)
                cam.position = _xyz(np.asarray(target) + CAMERA_OFFSET_M)
                cam.look_at = target
                continue
            shift = np.asarray(target) - np.asarray(cam.look_at)
            cam.position = _xyz(np.asarray(cam.position) + shift)

    def _step(self, session: st.Session, sub: st.StreamSubscriber) -> None:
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
            t_s, poses = best.frame(self._clock(best, now))
            self._pose(best.address, best.geometry, poses, t_s)
            return
        self._tick = None
        if self.paused.value:
            self._progress()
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
            figures = "—" if best is None else (
                f"{physical(p.get('best_terms') or {})} (score {best:.4g})"
                if best < OK_SCORE_BOUND else f"no ok evaluation yet (score {best:.4g})")
            lines.append(f"**{r}** ({'live' if alive else 'ended'}): generation "
                         f"{p.get('generation')}, {p.get('evaluations')} evaluations, best "
                         f"{figures}")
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
        self._chart(runs)

    def _chart(self, runs: list[str]) -> None:
        """Every run's best so far against evaluations: its distance (mm; waypoints
        reached for checkpoints) or its score on a log scale."""
        score = self.chart.value == CHART_SCORE
        hists = {r: chart_history(self.state.progress[r].get("history") or [], score)
                 for r in sorted(runs)}
        hists = {r: h for r, h in hists.items() if len(h)}
        key = (score, tuple((r, len(h)) for r, h in hists.items()))
        if not hists or key == self._chart_key:
            return
        self._chart_key = key
        x, ys = chart_data(hists)
        terms = [self.state.progress[r].get("best_terms") or {} for r in hists]
        label = "best score (minimized, log)" if score else " / ".join(sorted(
            {f"best {lab} ({unit})" for lab, unit, _ in map(headline, terms)}))
        series = (uplot.Series(label="evaluations"), *(
            uplot.Series(label=r, stroke=RUN_COLOURS[k % len(RUN_COLOURS)], width=2)
            for k, r in enumerate(hists)))
        with self.server.atomic():
            self.plot.series = series
            self.plot.scales = {"x": uplot.Scale(time=False, auto=True),
                                "y": uplot.Scale(distr=3, log=10) if score
                                else uplot.Scale(auto=True)}
            self.plot.axes = (uplot.Axis(label="evaluations"), uplot.Axis(label=label,
                                                                          size=70))
            self.plot.title = "best so far, every run"
            self.plot.data = (x, *ys)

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


def chart_history(history: list[Any], score: bool) -> np.ndarray:
    """(n, 2) [evaluations, value] of a progress history: its score (``score``) or its
    physical quantity (the third element; histories without one have none)."""
    rows = []
    for h in history:
        if not isinstance(h, list | tuple) or len(h) < 2:
            continue
        v = h[1] if score else (h[2] if len(h) > 2 else None)
        if isinstance(v, int | float) and math.isfinite(v) and (v > 0 or not score):
            rows.append((float(h[0]), float(v)))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 2)


def chart_data(hists: dict[str, np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """One x (every evaluation count any run reports) and, per run, its best so far at
    each x (NaN before its first point and after its last)."""
    x = np.unique(np.concatenate([h[:, 0] for h in hists.values()]))
    ys = []
    for h in hists.values():
        k = np.searchsorted(h[:, 0], x, side="right") - 1
        y = np.where(k >= 0, h[np.clip(k, 0, None), 1], np.nan)
        ys.append(np.where(x <= h[-1, 0], y, np.nan))
    return x, ys
