"""Live states over real zenoh sessions on loopback (free ports, every session closed)."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from services import streaming as st
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
from store.recording import read_recording
from tests.support import free_endpoint, wait_for

REQ = EvalRequest("r000.default.g0000.c000", "r01", {}, {}, "walk", 1.0).as_dict()


def drain(sub: st.StreamSubscriber, enough: Callable[[list[st.Event]], bool],
          *kinds: str, timeout_s: float = 5.0) -> list[st.Event]:
    """Events of ``kinds`` polled until ``enough(events)`` or the timeout."""
    got: list[st.Event] = []
    deadline = time.monotonic() + timeout_s
    while not enough(got) and time.monotonic() < deadline:
        got += [e for e in sub.poll() if e.kind in kinds]
        time.sleep(0.01)
    return got


@pytest.fixture
def viewer(zenoh_pair: tuple[st.RunStream, zenoh.Session]
           ) -> Iterator[tuple[zenoh.Session, st.StreamSubscriber]]:
    _, s = zenoh_pair
    sub = st.StreamSubscriber(s, "run-a", frames=256)
    yield s, sub
    sub.close()


def test_frame_codec_round_trips_float32_poses() -> None:
    poses = np.random.default_rng(1).normal(size=(13, 7))
    f = st.decode_frame(st.encode_frame(7, 1.25, poses, t_pub=5.0))
    assert (f.seq, f.t_s, f.t_pub) == (7, 1.25, 5.0)
    np.testing.assert_array_equal(f.poses, poses.astype(np.float32))
    assert len(st.encode_frame(0, 0.0, poses)) == st.FRAME_HEADER.size + 13 * 7 * 4 == 392


def test_bad_key_chunks_are_refused() -> None:
    for bad in ("a/b", "*", "", "$x", "a b"):
        with pytest.raises(st.StreamError):
            st.chunk(bad)


def _matched(fp: st.FramePublisher) -> bool:
    return fp._frame is not None and bool(fp._frame.matching_status.matching)


def test_frames_decode_to_the_simulated_poses(
        hub: st.RunStream, viewer: tuple[zenoh.Session, st.StreamSubscriber]) -> None:
    _, sub = viewer
    produced: dict[float, np.ndarray] = {}
    with st.WorkerStream(hub.endpoint, "run-a", 0, max_wall_hz=0) as ws:  # every 1/30 s slot
        with ws.evaluation(REQ) as fp:
            wait_for(lambda: _matched(fp))

            def on_frame(t: float, poses: np.ndarray) -> None:
                produced[t] = poses.copy()
                fp.send(t, poses)

            # as an evaluator streams: the poses are read only for the frames due
            rec = evaluate_request(EvalRequest.from_dict(REQ), ws.context, on_frame=on_frame,
                                   frame_due=fp.due)
            fp.end({"score": rec.score, "status": rec.status.value})
        events = drain(sub, lambda got: len(got) >= fp.sent, "frame")
    # one frame per 1/30 s slot: ticks at 0.02, 0.04 ... 1.0 s fill the slots 0..30, and
    # the 50 ticks' other 19 asked for no poses
    assert rec.status.value == "ok" and fp.sent == len(events) == len(produced) == 31
    for e in events:
        assert e.ev == REQ["candidate_id"] and e.frame is not None
        np.testing.assert_array_equal(e.frame.poses, produced[e.frame.t_s].astype(np.float32))
    assert [e.frame.seq for e in events if e.frame] == list(range(31))


def test_frames_are_capped_per_wall_second_but_not_at_real_time(
        hub: st.RunStream, viewer: tuple[zenoh.Session, st.StreamSubscriber]) -> None:
    _, sub = viewer
    poses = np.zeros((3, 7))
    with st.WorkerStream(hub.endpoint, "run-a", 0, max_wall_hz=20.0) as ws:
        with ws.evaluation(REQ) as fp:
            wait_for(lambda: _matched(fp))
            t0 = time.monotonic()
            for k in range(300):  # 10 simulated s as fast as possible: 300 slots of 1/30 s
                fp.on_frame((k + 1) / 30.0, poses)
                time.sleep(0.002)
            wall = time.monotonic() - t0
            fast = fp.sent
            assert fast <= 20.0 * wall + 2 and fp.capped == 300 - fast and fast >= 5
            t1 = time.monotonic()
            for k in range(300, 330):  # then 30 per wall second for 1 s: ~20 pass the cap
                time.sleep(1 / 30)
                fp.on_frame((k + 1) / 30.0, poses)
            slow, wall = fp.sent - fast, time.monotonic() - t1  # sleeps overrun under load
            assert min(30.0, 20.0 * wall) - 5 <= slow <= 20.0 * wall + 2
        sent, capped = fp.sent, fp.capped
        with ws.evaluation(REQ) as fp:
            fp.max_wall_hz = 60.0  # the default: real-time playback at 30 per s is never capped
            wait_for(lambda: _matched(fp))
            for k in range(30):
                time.sleep(1 / 30)
                fp.on_frame((k + 1) / 30.0, poses)
            assert (fp.sent - sent, fp.capped - capped) == (30, 0)
        drain(sub, lambda got: len(got) >= fast + slow + 30, "frame")


def test_nothing_is_published_without_a_subscriber(hub: st.RunStream) -> None:
    with st.WorkerStream(hub.endpoint, "run-a", 0) as ws, ws.evaluation(REQ) as fp:
        for k in range(50):
            fp.on_frame(0.02 * (k + 1), np.zeros((3, 7)))
    assert fp.sent == 0 and fp.skipped == 31  # every slot of (0, 1] s skipped


def test_an_evaluation_nobody_watches_reads_no_link_poses_and_scores_the_same(
        hub: st.RunStream, monkeypatch: pytest.MonkeyPatch) -> None:
    from legbots_core.sim.world import World

    reads = []
    link_poses = World.link_poses

    def counted(self: World) -> Any:
        reads.append(1)
        return link_poses(self)

    req = EvalRequest.from_dict(REQ)
    with st.WorkerStream(hub.endpoint, "run-a", 0) as ws:
        alone = evaluate_request(req, ws.context)
        monkeypatch.setattr(World, "link_poses", counted)  # the real one, counted
        with ws.evaluation(REQ) as fp:
            rec = evaluate_request(req, ws.context, on_frame=fp.send, frame_due=fp.due)
    assert (fp.sent, fp.skipped, len(reads)) == (0, 31, 0)
    assert (rec.score, rec.status, rec.terms) == (alone.score, alone.status, alone.terms)


def test_a_late_viewer_fetches_the_geometry_and_the_meta(hub: st.RunStream) -> None:
    with st.WorkerStream(hub.endpoint, "run-a", 0) as ws:
        with ws.evaluation(REQ) as fp:
            rec = evaluate_request(EvalRequest.from_dict(REQ), ws.context, on_frame=fp.on_frame)
        # the evaluation is over; a viewer joins now
        s = st.open_client(hub.endpoint)
        try:
            geo = wait_for(lambda: st.fetch_geometry(s, rec.robot_address, 2.0))
        finally:
            s.close()
    robot, _, _ = WorkerContext().robot("r01", {})
    assert geo is not None and geo.robot == robot.name
    assert [name for name, _ in geo.links] == [ln.name for ln in robot.links]
    for key, mesh in robot.meshes.items():
        np.testing.assert_array_equal(geo.meshes[key][0], mesh.vertices.astype(np.float32))
        np.testing.assert_array_equal(geo.meshes[key][1], mesh.faces)
    assert fp.meta["robot_address"] == rec.robot_address and fp.meta["state"] == "running"


def test_a_worker_serves_the_robots_its_context_returned_and_worker_0_the_store(
        hub: st.RunStream) -> None:
    _, elsewhere, _ = WorkerContext().robot("r01", {"L1": 60.0})  # in the store, not here
    with st.WorkerStream(hub.endpoint, "run-a", 1) as ws, \
            st.WorkerStream(hub.endpoint, "run-a", 0) as first:
        assert ws.compiled(elsewhere) is None  # neither evaluated here nor served from the store
        from_store = first.compiled(elsewhere)
        assert from_store is not None and first.compiled("0" * 64) is None
        ws.context.max_robots = 1
        with ws.evaluation(REQ) as fp:
            a, at_a, hit = ws.context.robot("r01", {})
            assert not hit and ws.compiled(at_a) is a
            assert fp.meta["robot_address"] == at_a
            assert fp.meta["links"] == [ln.name for ln in a.links]
            b, at_b, _ = ws.context.robot("r01", {"L1": 60.0})
            assert at_b == elsewhere and fp.meta["robot_address"] == at_b
            assert [ln.name for ln in b.links] == [ln.name for ln in from_store.links]
            again, _, hit = ws.context.robot("r01", {})  # a memory miss again (max 1)...
            assert not hit and fp.meta["robot_address"] == at_a
        assert ws.compiled(at_a) is again and ws.compiled(at_b) is None  # ...kept as many


def test_the_context_tells_on_robot_every_robot_it_returns() -> None:
    told: list[tuple[str, str]] = []
    ctx = WorkerContext(on_robot=lambda robot, address: told.append((robot.name, address)))
    got = [ctx.robot("r01", {}), ctx.robot("r01", {}), ctx.robot("r01", {"L1": 60.0})]
    assert [hit for _, _, hit in got] == [False, True, False]
    assert told == [(robot.name, address) for robot, address, _ in got]


def test_liveliness_appears_and_disappears_with_a_run() -> None:
    ep = free_endpoint()
    run = st.RunStream("run-b", ep)
    try:
        s = st.open_client(ep)
        try:
            sub = st.StreamSubscriber(s)
            assert wait_for(lambda: st.run_token("run-b") in st.alive(s))
            with st.WorkerStream(ep, "run-b", 3):
                assert wait_for(lambda: st.worker_token("run-b", 3) in st.alive(s))
            gone = wait_for(lambda: st.worker_token("run-b", 3) not in st.alive(s))
            assert gone
            worker = st.worker_token("run-b", 3)
            seen = [(e.data["key"], e.data["alive"]) for e in
                    drain(sub, lambda got: any(e.data == {"key": worker, "alive": False}
                                               for e in got), "alive")]
            assert (st.run_token("run-b"), True) in seen  # (history and live may both tell)
            # A token declared while the subscription's history query is answered may be told
            # twice (history and live): repeats aside, it appears, then disappears.
            states = [a for k, a in seen if k == worker]
            changes = [a for i, a in enumerate(states) if i == 0 or a != states[i - 1]]
            assert changes == [True, False], states
            sub.close()
        finally:
            s.close()
    finally:
        run.close()
    # the hub (and its run token) is gone: a new client cannot even connect
    with pytest.raises(st.StreamError):
        st.open_client(ep)


def test_malformed_and_unknown_version_payloads_are_ignored_with_a_warning(
        hub: st.RunStream, viewer: tuple[zenoh.Session, st.StreamSubscriber],
        caplog: pytest.LogCaptureFixture) -> None:
    _, sub = viewer
    good = st.encode_frame(0, 0.5, np.ones((2, 7)))
    future = bytearray(good)
    future[4:6] = (2).to_bytes(2, "little")
    key = st.eval_key("run-a", "e1", "frame")
    with st.WorkerStream(hub.endpoint, "run-a", 0) as ws:  # another client publishes
        wait_for(lambda: ws.session.declare_publisher(key).matching_status.matching)
        for payload in (b"junk", bytes(future), good[:-4], good):
            ws.session.put(key, payload)
        ws.session.put(st.eval_key("run-a", "e1", "meta"), b"{not json")
        ws.session.put(st.progress_key("run-a"), json.dumps([1, 2]))
        with caplog.at_level(logging.WARNING, "legbots.streaming"):
            events = drain(sub, lambda got: bool(got) and sub.rejected >= 5,
                           "frame", "meta", "progress")
    assert [(e.kind, e.frame.seq if e.frame else None) for e in events] == [("frame", 0)]
    assert sub.rejected == 5
    assert "unknown frame version 2" in caplog.text


SUBSCRIBER = """
import sys, time, zenoh
from services import streaming as st
s = st.open_client(sys.argv[1])
def crash(sample):
    raise RuntimeError("viewer bug")
s.declare_subscriber("legbots/**", crash)
print("ready", flush=True)
time.sleep(60)
"""


def test_a_crashing_subscriber_does_not_disturb_the_run(hub: st.RunStream) -> None:
    alone = evaluate_request(EvalRequest.from_dict(REQ), WorkerContext())
    proc = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, hub.endpoint],
                            stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        # No wall-clock cap: the frames sent before the kill depend on simulated time
        # only (30 Hz × 0.5 s), not on how fast this machine simulates.
        with st.WorkerStream(hub.endpoint, "run-a", 0, max_wall_hz=0) as ws, \
                ws.evaluation(REQ) as fp:
            wait_for(lambda: _matched(fp))

            def on_frame(t: float, poses: np.ndarray) -> None:
                fp.on_frame(t, poses)
                if t >= 0.5 and proc.poll() is None:
                    proc.send_signal(signal.SIGKILL)  # the subscriber dies mid-run
                    proc.wait()

            streamed = evaluate_request(EvalRequest.from_dict(REQ), ws.context, on_frame)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and fp.sent > 10
    assert streamed.score == alone.score and streamed.terms == alone.terms


def test_a_second_hub_on_a_taken_endpoint_becomes_a_client(hub: st.RunStream) -> None:
    with st.RunStream("run-c", hub.endpoint) as other:
        assert (hub.role, other.role) == ("hub", "client")
        s = st.open_client(hub.endpoint)
        try:
            assert wait_for(lambda: st.run_token("run-c") in st.alive(s))
        finally:
            s.close()


LEDGER = """
import json, sys
from pathlib import Path
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
from store.recording import read_recording
from tests.support import free_endpoint, wait_for
from store.ledger import LedgerWriter
req = EvalRequest.from_dict(json.loads(sys.argv[2]))
rec = evaluate_request(req, WorkerContext())
with LedgerWriter(Path(sys.argv[1]), "replay-run") as log:
    log.append("problem", {"robot": req.robot, "task": req.task, "duration_s": req.duration_s,
                           "simulation": {}, "seed": req.seed})
    log.append("evaluation", {"candidate_id": req.candidate_id, "score": rec.score,
                              "terms": rec.terms, "status": rec.status.value, "seed": req.seed,
                              "params": {**req.robot_values, **req.gait_values}})
"""


@pytest.mark.slow
def test_replay_re_simulates_the_ledger_bit_identically_and_streams_it(
        hub: st.RunStream, tmp_path: Path) -> None:
    req = {**REQ, "robot_values": {"L1": 60.0}, "gait_values": {"freq": 1.7}}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # the ledger's evaluation as in a Ray worker
    subprocess.run([sys.executable, "-c", LEDGER, str(tmp_path), json.dumps(req)], env=env,
                   check=True, capture_output=True)
    s = st.open_client(hub.endpoint)
    try:
        sub = st.StreamSubscriber(s, "replay-run", frames=256)
        out = subprocess.run(
            [sys.executable, "-c", "from services.cli.app import main; main()", "replay",
             "replay-run", "--best", "--fast", "--stream", hub.endpoint, "--wait", "5",
             "--store", str(tmp_path), "--record", str(tmp_path / "best.zarr")],
            capture_output=True, text=True, timeout=120)
        events = drain(sub, lambda got: any(e.data.get("state") == "done" for e in got),
                       "frame", "meta")
        sub.close()
    finally:
        s.close()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "bit-identical to the ledger" in " ".join(out.stdout.split())
    frames = [e for e in events if e.kind == "frame"]
    metas = [e.data for e in events if e.kind == "meta"]
    assert len(frames) == 31 and metas[-1]["state"] == "done" and metas[-1]["replay"]
    arrays, meta = read_recording(tmp_path / "best.zarr")
    np.testing.assert_array_equal(frames[-1].frame.poses,  # the last frame is t = 1 s
                                  arrays["link_poses"][-1].astype(np.float32))
    assert meta["candidate_id"] == REQ["candidate_id"]


@pytest.mark.slow
def test_evaluator_actors_stream_and_close_their_sessions(
        ray_cluster: Any, hub: st.RunStream,
        viewer: tuple[zenoh.Session, st.StreamSubscriber]) -> None:
    """On the session's Ray: a Ray of its own, shut down at the end, would stop the
    session's cluster for every later test."""
    from services import actors

    s, sub = viewer
    pool = actors.EvaluatorPool("run-a", 1, stream_endpoint=hub.endpoint,
                                stream_rates={"max_wall_hz": 0.0})  # every 1/30 s slot
    try:
        actors.wait_until_ready(pool)
        assert wait_for(lambda: st.worker_token("run-a", 0) in st.alive(s))
        recs = pool.run([EvalRequest.from_dict(REQ)])
        events = drain(sub, lambda got: any(e.data.get("state") == "done" for e in got),
                       "frame", "meta")
        geo = st.fetch_geometry(s, recs[REQ["candidate_id"]].robot_address)
    finally:
        pool.close()
    gone = wait_for(lambda: st.worker_token("run-a", 0) not in st.alive(s))
    assert recs[REQ["candidate_id"]].status.value == "ok"
    # 31 slots in 1 s (the rates reach the actor: the default cap would send about 15)
    assert sum(e.kind == "frame" for e in events) >= 25 and geo is not None and gone
    done = [e.data for e in events if e.kind == "meta" and e.data.get("state") == "done"]
    assert done[-1]["terms"]["x_mm"] == recs[REQ["candidate_id"]].terms["x_mm"]  # watch's
    # the actor's own accounting (tests/benchmarks/timeline.py): the frame callback is
    # part of the simulation, the evaluation part of the call, the call inside its span
    tm = recs[REQ["candidate_id"]].timings_s
    assert 0.0 < tm["stream_s"] < tm["sim_s"] < tm["total_s"] <= tm["worker_s"]
    assert 0.0 < tm["worker_cpu_s"] and tm["start_unix"] < tm["end_unix"]


def test_watch_prints_progress_and_live_evaluations_in_physical_units_and_why_they_failed(
        hub: st.RunStream) -> None:
    from typer.testing import CliRunner

    from services.cli.app import app
    from services.coordinator import Progress

    stop = threading.Event()
    walk = {"x_mm": 2359.0, "speed_mm_s": 393.2, "energy_nms": 3.26, "impulse_ns": 0.25}
    blew_up = {"unstable_at_s": 1.24, "unstable_code": 1.0}

    def publish() -> None:
        with st.WorkerStream(hub.endpoint, "run-a", 1) as ws:
            k = 0
            while not stop.is_set():
                with ws.evaluation({**REQ, "candidate_id": f"e{k}"}) as fp:
                    fp.end({"score": 0.5, "status": "ok", "terms": walk})
                with ws.evaluation({**REQ, "candidate_id": f"u{k}"}) as fp:
                    fp.end({"score": 3.2e9, "status": "unstable", "terms": blew_up})
                hub.progress(Progress(generation=k, evaluations=k + 1, best_score=0.5,
                                      best_terms=walk))
                k += 1
                stop.wait(0.1)

    th = threading.Thread(target=publish)
    th.start()
    try:
        res = CliRunner().invoke(app, ["watch", "run-a", "--connect", hub.endpoint,
                                       "--duration", "1.5"])
    finally:
        stop.set()
        th.join(10)
    assert res.exit_code == 0, res.output
    out = " ".join(res.output.split())
    assert "run-a generation" in out and "best x 2359 mm, 393 mm/s" in out
    assert "(score 0.5)" in out and "+ legbots/alive/runs/run-a" in out
    assert "ok: x 2359 mm, 393 mm/s, E 3.26 N·m·s, C 0.25 N·s (score 0.5)" in out
    assert "unstable: the body flew off at 1.24 s; stopped (score 3.2e+09)" in out


def test_a_viewer_compiles_a_robot_no_worker_holds_any_more(hub: st.RunStream) -> None:
    from services.viewer import Compiler

    s = st.open_client(hub.endpoint)
    try:
        assert st.fetch_geometry(s, "0" * 64, timeout_s=0.5) is None  # nobody serves it
    finally:
        s.close()
    req = {**REQ, "robot_values": {"L1": 60.0}}
    geo = Compiler().geometry({"request": req})
    robot, _, _ = WorkerContext().robot("r01", {"L1": 60.0})
    assert [n for n, _ in geo.links] == [ln.name for ln in robot.links]
    assert {k: len(v[1]) for k, v in geo.meshes.items()} == {
        k: len(m.faces) for k, m in robot.meshes.items()}


def test_the_viewer_follows_the_newest_evaluation_until_it_goes_stale() -> None:
    from services.viewer import ViewState

    vs = ViewState()
    f = st.Frame(0, 0.0, 0.0, np.zeros((1, 7), np.float32))
    vs.apply(st.Event("frame", "r", "a", frame=f), now=10.0)
    vs.apply(st.Event("frame", "r", "b", frame=f), now=10.5)
    assert vs.newest(None, now=10.6) == "b"
    assert vs.newest("a", now=10.6) == "a"  # a still streams (last frame 0.6 s ago)
    assert vs.newest("a", now=11.2) == "b"  # a is stale: switch to the newest


def test_a_hub_refuses_to_listen_beyond_loopback_unless_opened(monkeypatch: pytest.MonkeyPatch
                                                                ) -> None:
    from services import streaming

    monkeypatch.delenv(streaming.ENV_OPEN, raising=False)
    with pytest.raises(streaming.StreamError, match="loopback"):
        streaming.open_hub("tcp/0.0.0.0:0")
    assert streaming.is_loopback("tcp/127.0.0.1:7447") and streaming.is_loopback("tcp/[::1]:1")
    assert not streaming.is_loopback("tcp/192.0.2.2:7447")
