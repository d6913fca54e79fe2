"""The viewer's camera follows the robot in a real browser; time controls; the chart."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services import streaming as st
from services.coordinator import Progress
from services.evaluation import EvalRequest
from services.viewer import CHART_SCORE, Viewer, chart_data, chart_history
from tests.services.cdp import CHROMIUM, chromium, free_port
from tests.services.viewer_drive import drive as drive_every


def drive(*args: Any, **kwargs: Any) -> None:
    """The viewer stepped every 0.03 s (a frame a browser sees soon)."""
    drive_every(*args, period_s=0.03, **kwargs)


WALK = {"x_mm": 240.0, "speed_mm_s": 120.0, "energy_nms": 1.0, "impulse_ns": 0.0}


@pytest.fixture
def hub_and_viewer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                   ) -> Iterator[tuple[st.RunStream, Viewer]]:
    monkeypatch.setenv("LEGBOTS_STORE", str(tmp_path / "store"))  # the viewer compiles here
    ep = f"tcp/127.0.0.1:{free_port()}"
    with st.RunStream("run-f", ep) as hub:
        v = Viewer(ep, "*", free_port())
        try:
            yield hub, v
        finally:
            v.server.stop()


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_the_camera_follows_the_robot_and_the_replay_pauses_scrubs_and_speeds_up(
        hub_and_viewer: tuple[st.RunStream, Viewer], tmp_path: Path) -> None:
    hub, v = hub_and_viewer
    req = EvalRequest("r000.default.g0000.c001", "r01", {}, {}, "walk", 2.0)
    p = Progress(evaluations=1, best_score=1e-3, best_terms=WALK,
                 best_candidate=req.candidate_id, best_request=req.as_dict())
    with chromium(tmp_path / "profile") as page:
        page.call("Page.navigate", url=f"http://127.0.0.1:{v.server.get_port()}/")
        def told() -> bool:  # the browser has reported its camera: from then on it is led
            return any(c.camera.update_timestamp > 0.0 for c in v.server.get_clients().values())

        drive(v, hub, p, lambda: v.best is not None and told() and v.frames_drawn > 3)
        assert v.best is not None and v.server.get_clients()
        v.scrub_to(0.0)  # the walk from its start, whenever the browser told its camera
        drive(v, hub, p, lambda: v.sim_time.value < 0.5)
        v.speed.value = "2"  # 2 s of walking in one (then half a second of rest, a new lap)
        drive(v, hub, p, lambda: v.sim_time.value >= 1.5, timeout_s=30)
        base = np.array(v.links[0].position)  # the base as drawn in a late frame
        assert 1.5 <= v.sim_time.value <= 2.0 and np.hypot(*base[:2]) > 0.05  # walked away
        client = next(iter(v.server.get_clients().values()))
        look_at = np.array(client.camera.look_at)
        assert np.linalg.norm(look_at - base) < 0.02, (look_at, base)
        # at the distance a new browser starts from (0.78 m), not the browser's default 5 m
        assert abs(np.linalg.norm(np.array(client.camera.position) - base) - 0.78) < 0.05
        grid = np.array(v.grid.position)
        assert np.abs(grid[:2] - base[:2]).max() <= 0.25 + 1e-9  # the ground stays under it
        # pause: the shown time stops
        v.paused.value = True
        drive(v, hub, p, lambda: False, timeout_s=0.2)
        held = v.sim_time.value
        drive(v, hub, p, lambda: False, timeout_s=0.5)
        assert v.sim_time.value == held
        # scrub: the slider's callback takes the replay to 0.5 s, paused there
        v.scrub_to(0.5)
        drive(v, hub, p, lambda: False, timeout_s=0.2)
        assert abs(v.sim_time.value - 0.5) <= 0.03
        assert np.linalg.norm(np.array(v.links[0].position) - base) > 0.01
        errors = page.errors()
    assert not [e for e in errors if "favicon" not in e], errors


def test_the_chart_plots_every_run_in_mm_or_its_score_on_a_log_scale(
        hub_and_viewer: tuple[st.RunStream, Viewer]) -> None:
    hub, v = hub_and_viewer
    other = st.RunStream("run-g", hub.endpoint)  # a second run on the same hub
    try:
        p1 = Progress(evaluations=3, best_score=2e-3, best_terms=WALK)
        p2 = Progress(evaluations=5, best_score=4e-3, best_terms={**WALK, "x_mm": 120.0})
        v.pick.value = "follow newest"  # nothing to replay
        session = st.open_client(v.ep)
        try:
            sub = st.StreamSubscriber(session, "*", frames=16)
            try:
                deadline = time.monotonic() + 20
                while len(v.state.progress) < 2 and time.monotonic() < deadline:
                    hub.progress(p1)
                    other.progress(p2)
                    v._step(session, sub)
                    time.sleep(0.05)
                v._step(session, sub)
                assert [s.get("label") for s in v.plot.series] == [
                    "evaluations", "run-f", "run-g"]
                assert v.plot.axes[1]["label"] == "best distance (mm)"
                assert v.plot.axes[0]["label"] == "evaluations"
                x, y1, y2 = v.plot.data
                assert list(x) == [3.0, 5.0]  # each run until its own last evaluation
                assert y1[0] == 240.0 and np.isnan(y1[1])
                assert np.isnan(y2[0]) and y2[1] == 120.0
                v.chart.value = CHART_SCORE
                v._step(session, sub)
                assert v.plot.scales["y"].get("distr") == 3  # logarithmic
                assert v.plot.data[2][-1] == 4e-3
            finally:
                sub.close()
        finally:
            session.close()
    finally:
        other.close()


def test_chart_histories_hold_each_run_until_its_last_evaluation() -> None:
    a = chart_history([[1, 0.5, 10.0], [4, 0.2, 30.0]], score=False)
    b = chart_history([[2, 0.9, None], [3, 0.7, 5.0], [6, 4e9]], score=False)
    assert a.tolist() == [[1.0, 10.0], [4.0, 30.0]] and b.tolist() == [[3.0, 5.0]]
    x, (ya, yb) = chart_data({"a": a, "b": b})
    assert x.tolist() == [1.0, 3.0, 4.0]
    assert ya.tolist() == [10.0, 10.0, 30.0]
    assert np.isnan(yb[0]) and yb[1] == 5.0 and np.isnan(yb[2])
    assert chart_history([[1, 0.5], [2, 0.0]], score=True).tolist() == [[1.0, 0.5]]
