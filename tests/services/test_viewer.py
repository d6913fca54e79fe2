"""The viewer follows the run's current best: it replays it here, faithfully, and switches."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services import streaming as st
from services.coordinator import Progress
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
from services.viewer import FOLLOW_NEWEST, Viewer
from tests.services.viewer_drive import drive
from tests.support import free_endpoint, free_port


def _request(cid: str, freq: float) -> EvalRequest:
    return EvalRequest(cid, "r01", {}, {"freq": freq}, "walk", 1.0)


@pytest.fixture
def hub_and_viewer() -> Iterator[tuple[st.RunStream, Viewer]]:
    with st.RunStream("run-v", free_endpoint()) as hub:
        v = Viewer(hub.endpoint, "*", free_port())
        try:
            yield hub, v
        finally:
            v.server.stop()


def test_the_viewer_replays_the_current_best_exactly_and_switches_to_a_better_one(
        hub_and_viewer: tuple[st.RunStream, Viewer]) -> None:
    hub, v = hub_and_viewer
    ctx = WorkerContext()
    first, second = _request("r000.default.g0000.c001", 1.0), _request(
        "r000.default.g0001.c002", 1.5)
    rec1, rec2 = evaluate_request(first, ctx), evaluate_request(second, ctx)
    assert rec1.score != rec2.score
    p = Progress(evaluations=1, best_score=rec1.score, best_candidate=first.candidate_id,
                 best_request=first.as_dict())
    drive(v, hub, p, lambda: v.best is not None and v.frames_drawn > 3)
    assert v.best is not None and v.best.candidate == first.candidate_id
    assert v.best.score == rec1.score == v.best.expected  # bit-identical replay
    assert v.shown == f"best {first.candidate_id}"
    assert v.robot_address == rec1.robot_address and len(v.links) == 13
    assert 0.0 < float(v.best.times[-1]) <= 1.0 and v.best.poses.shape[1:] == (13, 7)
    assert "the run's, exactly" in v.status.content
    drawn = np.array([h.position for h in v.links])  # the links sit at one replayed frame
    gaps = np.abs(v.best.poses[:, :, :3] - drawn[None]).max(axis=(1, 2))
    assert gaps.min() < 1e-6 and np.ptp(v.best.poses[:, :, 0]) > 1e-3  # and the robot moves
    # a better evaluation becomes the best: the viewer replays and shows it instead
    p2 = Progress(evaluations=2, best_score=rec2.score, best_candidate=second.candidate_id,
                  best_request=second.as_dict())
    drive(v, hub, p2, lambda: v.best is not None and v.best.candidate == second.candidate_id)
    assert v.best is not None and v.best.score == rec2.score
    assert v.shown == f"best {second.candidate_id}"
    # follow newest: no live evaluation, so nothing is followed
    v.pick.value = FOLLOW_NEWEST
    drive(v, hub, p2, lambda: False, timeout_s=0.3)
    assert v.shown is None


def test_a_best_that_cannot_be_replayed_is_skipped_not_fatal(
        hub_and_viewer: tuple[st.RunStream, Viewer]) -> None:
    hub, v = hub_and_viewer
    bad = EvalRequest("r000.default.g0000.c003", "no-such-robot", {}, {}, "walk", 1.0)
    p = Progress(evaluations=1, best_score=1.0, best_candidate=bad.candidate_id,
                 best_request=bad.as_dict())
    drive(v, hub, p, lambda: ("run-v", bad.candidate_id) in v.replay_failed, timeout_s=30.0)
    assert ("run-v", bad.candidate_id) in v.replay_failed and v.best is None


def test_a_taken_port_gives_the_next_free_one_and_the_store_is_the_one_given(
        tmp_path: Path) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        taken = held.getsockname()[1]
        v = Viewer(free_endpoint(), "*", taken, store=str(tmp_path / "store"))
        try:
            assert v.server.get_port() not in (taken, 0)
            assert v.compiler.ctx.cache.store.root.local == (tmp_path / "store").resolve()
        finally:
            v.server.stop()


def test_view_prints_the_url_it_listens_on(tmp_path: Path) -> None:
    """``legbots view`` on a taken port: the URL printed is the one that answers."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        taken = held.getsockname()[1]
        with st.RunStream("run-u", free_endpoint()) as hub:
            proc = subprocess.Popen(
                [sys.executable, "-c", "from services.cli.app import main; main()", "view",
                 "--connect", hub.endpoint, "--port", str(taken), "--store",
                 str(tmp_path / "store")], stdout=subprocess.PIPE, text=True,
                env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
            try:
                assert proc.stdout is not None
                lines = []
                while not lines or not lines[-1].startswith("viewer:"):  # after viser's box
                    lines.append(proc.stdout.readline())
                    assert lines[-1], "".join(lines)
                m = re.match(r"viewer: (http://127\.0\.0\.1:(\d+)/)", lines[-1])
                assert m and int(m.group(2)) != taken, lines
                page = urllib.request.urlopen(m.group(1), timeout=30).read()
                assert b"<html" in page.lower()
            finally:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
