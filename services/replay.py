"""Re-simulating an evaluation of a ledger: ``legbots replay`` and ``legbots analyze``.

The request is the ledger's (:func:`services.evaluation.ledger_request`), the robot
is compiled through the store, numpy runs on one BLAS thread as in the workers, so
the score and terms are the ledger's bit for bit; frames go to viewers when a stream
is given, the trajectory to a recording when asked.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from legbots_core.errors import LegbotsError
from legbots_core.sim.episode import simulate, task
from services import streaming as st
from services.evaluation import EvalRequest, WorkerContext, sim_settings, single_blas_thread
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
