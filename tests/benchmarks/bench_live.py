"""Live streaming: what a subscriber costs an evaluation, and frame latency on loopback.

The hub and the subscriber run in their own processes, as in a run (coordinator,
viewer); the worker is this process, with numpy's BLAS on one thread as in a Ray
worker (with two BLAS threads, zenoh's I/O thread waking on the other core makes
OpenBLAS spin-wait: +10 % in that configuration, which no worker has).

1. Wall time of one 6 s walk of r01 (the evaluation a worker runs) in five ways,
   interleaved: no stream at all, streaming with nobody subscribed (publisher
   matching skips everything; the link poses are not even read), the same as the
   evaluators streamed before (the poses read at every tick for a callback that
   dropped them), streaming at the defaults (30 frames per simulated
   second, at most 60 per wall second) with a subscriber attached in another
   process, and the same without the wall cap (30 per simulated second only: the
   simulation runs about 4x faster than real time, so about 120 frames per wall
   second). The figure is the ratio of the medians, subscriber against no stream
   (target <= 1.03).
2. End-to-end latency: frames published at 30 Hz wall (600 frames) from this process
   through the hub to the subscriber, which takes
   receive time - publication time (the frame header's wall clock; same machine).
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from legbots_core.sim.world import World
from services import streaming as st
from services.evaluation import EvalRequest, WorkerContext, evaluate_request, single_blas_thread
from tests.benchmarks.common import write

REQ = EvalRequest("bench.c000", "r01", {}, {"z": 60.0, "dx": 40.0, "freq": 1.5}, "walk")
SUBSCRIBER = """
import json, sys, time, zenoh
from services import streaming as st
from services.evaluation import single_blas_thread
s = st.open_client(sys.argv[1])
sub = s.declare_subscriber(st.eval_key("bench", "*", "frame"), zenoh.handlers.FifoChannel(4096))
print("ready", flush=True)
lat = []
while len(lat) < int(sys.argv[2]):  # blocking receive: a subscriber that costs no polling
    smp = sub.recv()
    lat.append(time.time() - st.decode_frame(smp.payload.to_bytes()).t_pub)
sub.undeclare(); s.close()
print(json.dumps({"frames": len(lat), "latency_s": lat}), flush=True)
"""


TOGGLED = """
import sys, zenoh
from services import streaming as st
from services.evaluation import single_blas_thread
s = st.open_client(sys.argv[1])
sub = None
for line in sys.stdin:  # "on": subscribe (blocking receive in a thread), "off": undeclare
    if line.strip() == "on":
        sub = s.declare_subscriber(st.eval_key("bench", "*", "frame"),
                                   zenoh.handlers.RingChannel(4096))
    elif sub is not None:
        sub.undeclare()
        sub = None
    print("ok", flush=True)
s.close()
"""
HUB = """
import sys
from services import streaming as st
from services.evaluation import single_blas_thread
with st.RunStream("bench", sys.argv[1]):
    print("ready", flush=True)
    sys.stdin.read()  # until the benchmark closes the pipe
"""


@contextmanager
def _hub(ep: str) -> Iterator[None]:
    """The hub in its own process, as the coordinator is in a run."""
    p = subprocess.Popen([sys.executable, "-c", HUB, ep], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        yield
    finally:
        assert p.stdin is not None
        p.stdin.close()
        p.wait(30)


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _subscriber(ep: str, frames: int) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, ep, str(frames)],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    return p


def _eval_s(ws: st.WorkerStream | None, ctx: WorkerContext,
            gated: bool = True) -> dict[str, float]:
    """Wall and CPU (this thread) seconds of one evaluation, frames sent, and the wall and
    CPU seconds spent in the frame callback. ``gated``: as an evaluator streams (the
    publisher's ``due`` asked first, the link poses read only for the frames sent); else
    ``on_frame`` at every tick with the poses read for it (the evaluators before)."""
    t, c = time.perf_counter(), time.thread_time()
    if ws is None:
        evaluate_request(REQ, ctx)
        return {"wall": time.perf_counter() - t, "cpu": time.thread_time() - c, "frames": 0,
                "cb_wall": 0.0, "cb_cpu": 0.0, "poses_cpu": 0.0}
    spent = [0.0, 0.0]

    def timed(f: Any) -> Any:
        def call(*args: Any) -> Any:
            t1, c1 = time.perf_counter(), time.thread_time()
            out = f(*args)
            spent[0] += time.perf_counter() - t1
            spent[1] += time.thread_time() - c1
            return out
        return call

    with ws.evaluation(REQ.as_dict()) as fp, _poses_timed() as poses_cpu:
        sent = fp.sent
        if gated:
            evaluate_request(REQ, ctx, timed(fp.send), frame_due=timed(fp.due))
        else:
            evaluate_request(REQ, ctx, timed(fp.on_frame))
    return {"wall": time.perf_counter() - t, "cpu": time.thread_time() - c,
            "frames": fp.sent - sent, "cb_wall": spent[0], "cb_cpu": spent[1],
            "poses_cpu": poses_cpu[0]}


@contextmanager
def _poses_timed() -> Iterator[list[float]]:
    """The CPU seconds (this thread) the real ``World.link_poses`` takes meanwhile, in [0]
    (the share of the evaluation reading poses)."""
    spent = [0.0]
    link_poses = World.link_poses

    def timed(world: World) -> Any:
        c = time.thread_time()
        out = link_poses(world)
        spent[0] += time.thread_time() - c
        return out

    World.link_poses = timed  # type: ignore[method-assign]
    try:
        yield spent
    finally:
        World.link_poses = link_poses  # type: ignore[method-assign]


def overhead(repeat: int = 8) -> dict[str, Any]:
    """Medians of the three ways and the ratios (see the module docstring).

    The three ways alternate evaluation by evaluation, in rotating order; one
    subscriber process subscribes or unsubscribes on command half a second before
    each evaluation (outside the timing). Wall-time ratios move with the machine's load; the CPU
    time of the evaluating thread much less.
    """
    ep = _endpoint()
    ways = ["none", "unsubscribed", "unsubscribed_ungated", "subscribed", "subscribed_uncapped"]
    runs: dict[str, list[dict[str, float]]] = {w: [] for w in ways}
    with _hub(ep), st.WorkerStream(ep, "bench", 0) as ws:
        sub = subprocess.Popen([sys.executable, "-c", TOGGLED, ep], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
        assert sub.stdin is not None and sub.stdout is not None

        def command(word: str) -> None:
            sub.stdin.write(word + "\n")  # type: ignore[union-attr]
            sub.stdin.flush()  # type: ignore[union-attr]
            assert sub.stdout.readline().strip() == "ok"  # type: ignore[union-attr]
            time.sleep(0.5)

        try:
            evaluate_request(REQ, ws.context)  # compile once, warm up
            cap = ws.frames.max_wall_hz
            for k in range(repeat):  # every order in turn; each run after the same pause
                for way in ways[k % len(ways):] + ways[:k % len(ways)]:
                    command("on" if way.startswith("subscribed") else "off")
                    ws.frames.max_wall_hz = 0.0 if way == "subscribed_uncapped" else cap
                    runs[way].append(_eval_s(None if way == "none" else ws, ws.context,
                                             gated=not way.endswith("_ungated")))
            ws.frames.max_wall_hz = cap
        finally:
            sub.stdin.close()
            sub.wait(30)

    def med(way: str, what: str) -> float:
        return statistics.median(r[what] for r in runs[way])

    return {"eval_wall_s": {k: med(k, "wall") for k in runs},
            "eval_cpu_s": {k: med(k, "cpu") for k in runs}, "samples": runs,
            "frames_per_eval": med("subscribed", "frames"),
            "frames_per_eval_uncapped": med("subscribed_uncapped", "frames"),
            "unsubscribed_frames": med("unsubscribed", "frames"),
            "callback_wall_ms_per_eval": med("subscribed", "cb_wall") * 1e3,
            "callback_cpu_ms_per_eval": med("subscribed", "cb_cpu") * 1e3,
            "callback_share": med("subscribed", "cb_cpu") / med("none", "cpu"),
            "ratio_subscribed": med("subscribed", "wall") / med("none", "wall"),
            "ratio_unsubscribed": med("unsubscribed", "wall") / med("none", "wall"),
            "ratio_unsubscribed_ungated": med("unsubscribed_ungated", "wall") / med("none", "wall"),
            "ratio_subscribed_uncapped": med("subscribed_uncapped", "wall") / med("none", "wall"),
            "cpu_ratio_subscribed": med("subscribed", "cpu") / med("none", "cpu"),
            "cpu_ratio_unsubscribed": med("unsubscribed", "cpu") / med("none", "cpu"),
            "cpu_ratio_unsubscribed_ungated": (med("unsubscribed_ungated", "cpu")
                                               / med("none", "cpu")),
            # within each evaluation (robust to the machine's speed, which moves the ratios
            # of medians by more than these shares): CPU reading link poses / the evaluation's
            "poses_share": {w: statistics.median(r["poses_cpu"] / r["cpu"] for r in runs[w])
                            for w in ways if w != "none"}}


def latency(n: int = 600, hz: float = 30.0) -> dict[str, Any]:
    """p50/p99/max of publication-to-delivery latency over ``n`` frames."""
    ep = _endpoint()
    poses = np.random.default_rng(0).normal(size=(13, 7))
    with _hub(ep), st.WorkerStream(ep, "bench", 0) as ws:
        sub = _subscriber(ep, n)
        with ws.evaluation(REQ.as_dict()) as fp:
            while not fp._frame.matching_status.matching:
                time.sleep(0.01)
            t0 = time.perf_counter()
            for k in range(n):
                time.sleep(max(0.0, t0 + k / hz - time.perf_counter()))
                fp.on_frame((k + 1) / hz, poses)
        out, _ = sub.communicate(timeout=60)
    got = json.loads(out.strip().splitlines()[-1])
    lat = np.array(got["latency_s"]) * 1e3
    return {"frames_sent": n, "frames_received": got["frames"],
            "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max())}


def main(out_dir: Path) -> dict[str, Any]:
    single_blas_thread()  # as in a Ray worker (OMP_NUM_THREADS=1): see live_cmd
    o = overhead()
    lat = latency()
    m, c = o["eval_wall_s"], o["eval_cpu_s"]
    print(f"6 s walk of r01, wall: no stream {m['none']:.3f} s, unsubscribed "
          f"{m['unsubscribed']:.3f} s (ratio {o['ratio_unsubscribed']:.3f}), subscriber attached "
          f"{m['subscribed']:.3f} s (ratio {o['ratio_subscribed']:.3f}, target <= 1.03; "
          f"{o['frames_per_eval']:.0f} frames); without the wall cap "
          f"{m['subscribed_uncapped']:.3f} s (ratio {o['ratio_subscribed_uncapped']:.3f}, "
          f"{o['frames_per_eval_uncapped']:.0f} frames)")
    print(f"  unsubscribed with the poses read at every tick (before the publisher's due): "
          f"{m['unsubscribed_ungated']:.3f} s (ratio {o['ratio_unsubscribed_ungated']:.3f}), "
          f"CPU ratio {o['cpu_ratio_unsubscribed_ungated']:.3f}")
    share = o["poses_share"]
    print("  CPU reading link poses, share of each evaluation's (median): " + ", ".join(
        f"{w} {100 * v:.2f} %" for w, v in share.items()))
    print(f"  CPU of the evaluating thread: {c['none']:.3f} / {c['unsubscribed']:.3f} / "
          f"{c['subscribed']:.3f} s (ratios {o['cpu_ratio_unsubscribed']:.3f}, "
          f"{o['cpu_ratio_subscribed']:.3f}); {o['frames_per_eval']:.0f} frames, frame callback "
          f"{o['callback_wall_ms_per_eval']:.1f} ms wall, {o['callback_cpu_ms_per_eval']:.1f} ms "
          f"CPU per evaluation ({100 * o['callback_share']:.1f} % of the evaluation's CPU)")
    print(f"latency over {lat['frames_received']}/{lat['frames_sent']} frames: p50 "
          f"{lat['p50_ms']:.3f} ms, p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.3f} ms")
    figures = {"overhead": o, "latency": lat, "target_ratio": 1.03,
               "load_average": list(os.getloadavg())}
    write(out_dir, "live", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
