"""A real browser (headless Chromium) opens ``legbots view`` while an evaluation streams."""

from __future__ import annotations

import base64
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from legbots_core.sim.episode import simulate, task
from services import streaming as st
from services.evaluation import EvalRequest, WorkerContext, sim_settings
from services.viewer import PART_RGB
from tests.services.cdp import CHROMIUM, chromium
from tests.support import free_port

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                "(apt-get install chromium; .ci/run installs it)")
REQ = EvalRequest("r000.default.g0000.c000", "r01", {}, {}, "walk", 1.0).as_dict()


def magenta_pixels(png: Path) -> int:
    """Pixels whose colour is the viewer's part colour, shaded (red and blue high, green low)."""
    import imageio.v3 as iio  # a dependency of viser

    img = np.asarray(iio.imread(png))[..., :3].astype(np.int32)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 90) & (b > 70) & (g < 0.45 * np.minimum(r, b))).sum())


def test_the_part_colour_is_magenta() -> None:
    r, g, b = PART_RGB
    assert r > 200 and b > 180 and g < 0.2 * min(r, b)


def screenshot_until(url: str, png: Path, profile: Path, done: Callable[[Path], bool],
                     timeout_s: float = 45.0) -> int:
    """Open ``url`` in headless Chromium (DevTools protocol) and screenshot it every
    second until ``done(png)``; returns the robot-coloured pixels of the last shot."""
    deadline = time.monotonic() + timeout_s
    with chromium(profile, timeout_s) as page:
        page.call("Page.navigate", url=url)
        while True:
            time.sleep(1.0)
            png.write_bytes(base64.b64decode(page.call("Page.captureScreenshot")["data"]))
            if done(png) or time.monotonic() > deadline:
                return magenta_pixels(png)


@pytest.fixture
def streaming_run() -> Iterator[tuple[str, st.WorkerStream]]:
    """A hub and a worker publishing r01's walk in a loop at 30 frames per simulated second."""
    poses: list[tuple[float, np.ndarray]] = []
    robot, _, _ = WorkerContext().robot("r01", {})
    simulate(robot, {}, task("walk", 1.0), sim_settings({}),
             on_frame=lambda t, p: poses.append((t, p.copy())))
    ep = f"tcp/127.0.0.1:{free_port()}"
    stop = threading.Event()
    with st.RunStream("browser-run", ep), st.WorkerStream(ep, "browser-run", 0) as ws:
        def publish() -> None:
            with ws.evaluation(REQ) as fp:
                ws.context.robot("r01", {})  # compiled: announced in the meta, served
                lap = 0
                while not stop.is_set():
                    for t, p in poses:
                        fp.on_frame(lap + t, p)
                        if stop.wait(0.02):
                            break
                    lap += 1

        th = threading.Thread(target=publish)
        th.start()
        try:
            yield ep, ws
        finally:
            stop.set()
            th.join(10)


def test_chromium_shows_the_robot_in_legbots_view(
        streaming_run: tuple[str, st.WorkerStream], tmp_path: Path) -> None:
    ep, ws = streaming_run
    port = free_port()
    cli = "from services.cli.app import main; main()"
    viewer = subprocess.Popen([sys.executable, "-c", cli, "view",
                               "--connect", ep, "--port", str(port)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    shot = tmp_path / "shot.png"
    try:
        url = f"http://127.0.0.1:{port}/"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url, timeout=1) as r:
                    if r.status == 200:
                        break
            except OSError:
                time.sleep(0.2)
        while ws.geometry.served == 0 and time.monotonic() < deadline:
            time.sleep(0.1)  # the viewer fetched the robot: it draws it within a frame
        time.sleep(0.5)
        fetched = ws.geometry.served  # 1: the viewer fetched the robot through the queryable
        assert CHROMIUM is not None
        pixels = screenshot_until(url, shot, tmp_path / "profile",
                                  lambda png: magenta_pixels(png) > 500)
    finally:
        viewer.send_signal(signal.SIGINT)
        try:
            log, _ = viewer.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            viewer.kill()
            log, _ = viewer.communicate()
    assert viewer.returncode == 0 and fetched == 1, log[-3000:]
    assert pixels > 500, f"only {pixels} robot-coloured pixels in the screenshot"
