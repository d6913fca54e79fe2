"""``legbots view``, ``legbots watch`` and ``legbots replay``: live states over zenoh."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import typer

from legbots_core.errors import LegbotsError
from legbots_core.sim.episode import simulate, task
from services import streaming as st
from services.cli.common import StoreOpt, console, err_console, user_errors
from services.evaluation import (
    EvalRequest,
    WorkerContext,
    ledger_request,
    sim_settings,
    single_blas_thread,
)
from services.runs import resolve_run
from store import ledger as ledgers
from store.recording import write_recording
from store.roots import open_root

EndpointOpt = Annotated[str | None, typer.Option(
    "--connect", help="The hub's zenoh endpoint (default: $LEGBOTS_ZENOH or "
    "tcp/127.0.0.1:7447).")]


@user_errors
def view(
    connect: EndpointOpt = None,
    run: Annotated[str | None, typer.Option("--run", help="Show only this run.")] = None,
    port: Annotated[int, typer.Option("--port", help="HTTP port on 127.0.0.1 (taken: the next "
                                      "free one; 0: any free one).")] = 8080,
    store: StoreOpt = None,
) -> None:
    """Open the web 3D viewer of live evaluations (http://127.0.0.1:PORT)."""
    from services.viewer import Viewer  # viser loads only for this command

    ep = st.endpoint(connect)
    v = Viewer(ep, st.chunk(run) if run else "*", port, store=store)
    console.print(f"viewer: http://127.0.0.1:{v.server.get_port()}/  (zenoh hub {ep}; "
                  "Ctrl-C stops)", highlight=False)
    try:
        v.serve()
    except KeyboardInterrupt:
        pass


def _fmt(x: Any) -> str:
    return "—" if not isinstance(x, int | float) or not math.isfinite(x) else f"{x:.5g}"


@user_errors
def watch(
    run: Annotated[str | None, typer.Argument(help="The run (default: every run).")] = None,
    connect: EndpointOpt = None,
    duration: Annotated[float | None, typer.Option(
        "--duration", help="Stop after this many seconds (default: Ctrl-C).")] = None,
) -> None:
    """Print the progress and the live evaluations of runs as they stream."""
    ep = st.endpoint(connect)
    deadline = math.inf if duration is None else time.monotonic() + duration
    key = st.chunk(run) if run else "*"
    console.print(f"watching {run or 'every run'} at {ep} (Ctrl-C stops)", highlight=False)
    try:
        while time.monotonic() < deadline:
            try:
                session = st.open_client(ep)
            except st.StreamError:
                time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
                continue
            try:
                sub = st.StreamSubscriber(session, key, frames=4)
                try:
                    _watch(sub, deadline)
                finally:
                    sub.close()
            finally:
                session.close()
    except KeyboardInterrupt:
        pass


def _watch(sub: st.StreamSubscriber, deadline: float) -> None:
    states: dict[str, str] = {}
    while time.monotonic() < deadline:
        for ev in sub.poll():
            if ev.kind == "progress":
                p = ev.data
                console.print(f"[bold]{ev.run}[/] generation {p.get('generation')}: "
                              f"{p.get('evaluations')} evaluations, best "
                              f"{_fmt(p.get('best_score'))} ({_fmt(p.get('evals_per_s'))}/s)",
                              highlight=False)
            elif ev.kind == "meta" and states.get(ev.ev) != ev.data.get("state"):
                states[ev.ev] = str(ev.data.get("state"))
                req = ev.data.get("request", {})
                if ev.data.get("state") == "done":
                    console.print(f"  {ev.ev}: {ev.data.get('status')}, score "
                                  f"{_fmt(ev.data.get('score'))}", highlight=False)
                else:
                    console.print(f"  {ev.ev}: live on worker {ev.data.get('worker')} "
                                  f"({req.get('robot')}, {req.get('task')})", highlight=False)
            elif ev.kind == "alive":
                console.print(f"{'+' if ev.data['alive'] else '-'} {ev.data['key']}",
                              highlight=False)
        time.sleep(0.05)


def pick_evaluation(records: tuple[dict[str, Any], ...], run: str, eval_id: str | None
                    ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(problem record, evaluation record): ``eval_id``, else the best ``ok`` evaluation.

    Raises:
        LegbotsError: no problem record (a run from before replays), or no such evaluation.
    """
    problems = [r for r in records if r.get("type") == "problem"]
    if not problems:
        raise LegbotsError(f"run {run!r} has no problem record: it cannot be replayed")
    evals = [r for r in records if r.get("type") == "evaluation"]
    if eval_id is not None:
        found = [r for r in evals if r.get("candidate_id") == eval_id]
        if not found:
            raise LegbotsError(f"run {run!r} has no evaluation {eval_id!r}")
        return problems[-1], found[-1]
    ok = [r for r in evals if r.get("status") == "ok" and r.get("score") is not None]
    if not ok:
        raise LegbotsError(f"run {run!r} has no successful evaluation yet")
    return problems[-1], min(ok, key=lambda r: float(r["score"]))


def replay_evaluation(run: str, req: EvalRequest, stream: st.RunStream | None,
                      realtime: bool, wait_s: float, record: Path | None,
                      store: str | None = None) -> dict[str, Any]:
    """Re-simulate ``req``, publishing its frames under ``run`` (paced to the wall clock).

    Returns:
        score, status, terms (and the recording's path).
    """
    single_blas_thread()
    robot, key, _ = WorkerContext(store).robot(req.robot, req.robot_values)
    # every frame: one evaluation asked for (and at real time 30 per s, under any cap)
    fp = st.FramePublisher(stream.session, run, max_wall_hz=0.0) if stream else None
    geo = st.GeometryServer(stream.session, {key: robot}.get) if stream else None
    try:
        if fp is not None:
            fp.begin(req.candidate_id, {"request": req.as_dict(), "robot_address": key,
                                        "links": [ln.name for ln in robot.links],
                                        "replay": True})
            deadline = time.monotonic() + wait_s
            while not fp._frame.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.05)  # give a viewer that is connecting a moment
        t0 = time.monotonic()

        def on_frame(t_s: float, poses: Any) -> None:
            if realtime:
                time.sleep(max(0.0, t0 + t_s - time.monotonic()))
            if fp is not None:
                fp.on_frame(t_s, poses)

        res = simulate(robot, req.gait_values, task(req.task, req.duration_s),
                       sim_settings(req.simulation), seed=req.seed, on_frame=on_frame,
                       record=record is not None)
        out: dict[str, Any] = {"score": res.score, "status": res.status.value,
                               "terms": dict(res.terms), "robot_address": key}
        if fp is not None:
            fp.end(out)
    finally:
        if geo is not None:
            geo.close()
    if record is not None and res.recording is not None:
        write_recording(record, res.recording, {
            "robot": req.robot, "robot_params": dict(robot.params), "gait": dict(req.gait_values),
            "task": req.task, "seed": req.seed, "score": res.score, "status": res.status.value,
            "link_names": [ln.name for ln in robot.links], "run": run,
            "candidate_id": req.candidate_id})
        out["recording"] = str(record)
    return out


def _as_logged(terms: Mapping[str, float]) -> dict[str, Any]:
    """The terms as the ledger holds them (JSON floats, non-finite values as null)."""
    return {k: (float(json.loads(json.dumps(v))) if math.isfinite(v) else None)
            for k, v in terms.items()}


@user_errors
def replay(
    run: Annotated[str, typer.Argument(help="The run id, or its beginning (see `legbots runs`).")],
    eval_id: Annotated[str | None, typer.Option(
        "--eval", help="Candidate id of the evaluation (default: the best).")] = None,
    best: Annotated[bool, typer.Option("--best", help="The best evaluation (default).")] = False,
    realtime: Annotated[bool, typer.Option(
        "--realtime/--fast", help="Pace the frames to the wall clock (default).")] = True,
    record: Annotated[Path | None, typer.Option(
        "--record", help="Keep the trajectory in a zarr group (FILE.zarr).")] = None,
    stream: Annotated[str | None, typer.Option(
        "--stream", help="zenoh endpoint (default: $LEGBOTS_ZENOH or tcp/127.0.0.1:7447).")
    ] = None,
    no_stream: Annotated[bool, typer.Option("--no-stream", help="Do not publish.")] = False,
    wait: Annotated[float, typer.Option(
        "--wait", help="Seconds to wait for a viewer before simulating.")] = 2.0,
    store: StoreOpt = None,
) -> None:
    """Re-simulate an evaluation from the run's ledger and publish it for viewers."""
    if best and eval_id is not None:
        raise LegbotsError("--best and --eval exclude each other")
    st.chunk(run)
    root = open_root(store)
    run = resolve_run(root, run)
    got = ledgers.verify(root, run)
    records = got.records
    if got.fault is not None:  # replay is the independent check: go on, say it is not trusted
        err_console.print(f"warning: run {run}: ledger {got.fault}; replaying the records as "
                          "they stand", markup=False, highlight=False)
        records = ledgers.read(root, run).records
    problem, rec = pick_evaluation(records, run, eval_id)
    req = ledger_request(problem, rec)
    live = None if no_stream else st.RunStream(run, st.endpoint(stream))
    try:
        if live is not None:
            console.print(f"replaying {req.candidate_id} of {run} on {live.endpoint} "
                          f"({live.role}); watch with legbots view --connect {live.endpoint}",
                          highlight=False)
        out = replay_evaluation(run, req, live, realtime and live is not None, wait, record,
                                store)
    finally:
        if live is not None:
            live.close()
    same_terms = _as_logged(out["terms"]) == rec.get("terms")
    same_score = _as_logged({"score": out["score"]})["score"] == rec.get("score")
    verdict = ("score and terms bit-identical to the ledger" if same_score and same_terms
               else "score DIFFERS from the ledger, terms bit-identical" if same_terms
               else "terms DIFFER from the ledger, score bit-identical" if same_score
               else "score and terms DIFFER from the ledger")
    console.print(f"{req.candidate_id}: {out['status']}, score {out['score']:.6g} "
                  f"(ledger {rec.get('score')}); {verdict}", highlight=False)
    if "recording" in out:
        console.print(f"trajectory: {out['recording']}", highlight=False)
    if not (same_score and same_terms):
        raise typer.Exit(1)

