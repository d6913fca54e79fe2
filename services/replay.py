"""Re-simulating an evaluation of a ledger: ``legbots replay`` and ``legbots analyze``.

The request is the ledger's (:func:`services.evaluation.ledger_request`), it runs
through the workers' one evaluation path (:func:`services.evaluation.evaluate_request`),
the robot is compiled through the store, numpy runs on one BLAS thread as in the
workers, so the score and terms are the ledger's bit for bit; frames go to viewers
when a stream is given, the trajectory to a recording when asked.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from legbots_core.errors import LegbotsError
from services import streaming as st
from services.evaluation import (
    EvalRecord,
    EvalRequest,
    WorkerContext,
    evaluate_request,
    single_blas_thread,
)
from store.recording import write_recording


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
                      store: str | None = None) -> EvalRecord:
    """Re-simulate ``req``, publishing its frames under ``run`` (paced to the wall clock).

    The evaluation is :func:`services.evaluation.evaluate_request`'s, as in a worker;
    the frames and the pacing only watch it.

    Returns:
        the record (a failure is a record too: status ``failed`` and its error); the
        trajectory is written to ``record`` when given.
    """
    single_blas_thread()
    ctx = WorkerContext(store)
    # the robot first, for the viewers' geometry and link names (the evaluation reuses it)
    robot, key, _ = ctx.robot(req.robot, req.robot_values)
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

        rec = evaluate_request(req, ctx, on_frame if fp is not None or realtime else None,
                               record=record is not None)
        if fp is not None:
            fp.end({"score": rec.score, "status": rec.status.value, "terms": dict(rec.terms),
                    "robot_address": rec.robot_address, "error": rec.error})
    finally:
        if geo is not None:
            geo.close()
    if record is not None and rec.recording is not None:
        write_recording(record, rec.recording, {
            "robot": req.robot, "robot_params": dict(robot.params), "gait": dict(req.gait_values),
            "task": req.task, "seed": req.seed, "score": rec.score, "status": rec.status.value,
            "link_names": [ln.name for ln in robot.links], "run": run,
            "candidate_id": req.candidate_id})
    return rec
