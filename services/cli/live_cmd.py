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
from legbots_core.scores import OK_SCORE_BOUND
from services import streaming as st
from services.cli.common import StoreOpt, console, err_console, user_errors
from services.evaluation import ledger_request
from services.quantities import fmt_score, outcome, physical
from services.replay import pick_evaluation, replay_evaluation
from services.runs import resolve_run
from store import ledger as ledgers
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


def _best(p: Mapping[str, Any]) -> str:
    """A progress's best in physical units, its score beside them."""
    score = p.get("best_score")
    if score is None:
        return "—"
    terms = p.get("best_terms") or {}
    figures = physical(terms) if score < OK_SCORE_BOUND else "no ok evaluation yet"
    return f"{figures} (score {fmt_score(score)})"


def _done(meta: Mapping[str, Any]) -> str:
    """A finished evaluation: its figures, or why it failed, was unstable or infeasible."""
    return outcome(str(meta.get("status")), meta.get("terms") or {}, meta.get("score"),
                   meta.get("error"))


def _watch(sub: st.StreamSubscriber, deadline: float) -> None:
    states: dict[str, str] = {}
    while time.monotonic() < deadline:
        for ev in sub.poll():
            if ev.kind == "progress":
                p = ev.data
                console.print(f"[bold]{ev.run}[/] generation {p.get('generation')}: "
                              f"{p.get('evaluations')} evaluations, best "
                              f"{_best(p)} ({_fmt(p.get('evals_per_s'))}/s)",
                              highlight=False)
            elif ev.kind == "meta" and states.get(ev.ev) != ev.data.get("state"):
                states[ev.ev] = str(ev.data.get("state"))
                req = ev.data.get("request", {})
                if ev.data.get("state") == "done":
                    console.print(f"  {ev.ev}: {_done(ev.data)}", highlight=False)
                else:
                    console.print(f"  {ev.ev}: live on worker {ev.data.get('worker')} "
                                  f"({req.get('robot')}, {req.get('task')})", highlight=False)
            elif ev.kind == "alive":
                console.print(f"{'+' if ev.data['alive'] else '-'} {ev.data['key']}",
                              highlight=False)
        time.sleep(0.05)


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
    same_terms = _as_logged(out.terms) == rec.get("terms")
    same_score = _as_logged({"score": out.score})["score"] == rec.get("score")
    verdict = ("score and terms bit-identical to the ledger" if same_score and same_terms
               else "score DIFFERS from the ledger, terms bit-identical" if same_terms
               else "terms DIFFER from the ledger, score bit-identical" if same_score
               else "score and terms DIFFER from the ledger")
    console.print(f"{req.candidate_id}: {out.status.value}, score {out.score:.6g} "
                  f"(ledger {rec.get('score')}); {verdict}", highlight=False)
    if out.error is not None:
        err_console.print(f"replay error: {out.error}", markup=False, highlight=False)
    if record is not None and out.recording is not None:
        console.print(f"trajectory: {record}", highlight=False)
    if not (same_score and same_terms):
        raise typer.Exit(1)
