"""``legbots runs``, ``legbots status RUN``, ``legbots best RUN``: what the ledgers hold.

``best`` of a multi-objective run (``[task] objectives``) lists its Pareto front after the
best score; ``--front distance,energy`` lists the front of any run over those objectives.
"""

from __future__ import annotations

import json
import shlex
from typing import Annotated, Any

import typer
from rich.table import Column, Table
from rich.text import Text

from legbots_core.errors import LegbotsError
from services.analysis import timing
from services.cli.common import StoreOpt, console, err_console, existing_root, user_errors
from services.quantities import (
    fmt_score,
    headline,
    parameter_table,
    physical,
    summary_fields,
    term_unit,
    why,
)
from services.runs import (
    CampaignProgress,
    Front,
    RunSummary,
    all_runs,
    campaigns,
    front,
    resolve_run,
    summarize,
)

RunArg = Annotated[str, typer.Argument(help="Run id, or its beginning (see `legbots runs`).")]


def _warn_fault(s: RunSummary) -> None:
    if s.fault is not None:
        err_console.print(f"warning: run {s.run_id}: ledger {s.fault}; its records are shown "
                          "as they stand", markup=False, highlight=False)


def _fmt(v: Any) -> str:
    return f"{v:.5g}" if isinstance(v, float) else "—" if v is None else str(v)


JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable.")]


def _figures(rec: dict[str, Any] | None) -> str:
    """An evaluation in the task's physical units, or why it is not ok."""
    if rec is None:
        return "—"
    status = str(rec.get("status", "?"))
    if status == "ok":
        return physical(rec.get("terms") or {})
    return f"{status}: {why(status, rec.get('terms') or {}, rec.get('error'))}"


def _headline(rec: dict[str, Any] | None) -> str:
    if rec is None or rec.get("status") != "ok":
        return "—"
    _, unit, value = headline(rec.get("terms") or {})
    return "—" if value is None else f"{value:.0f} {unit}"


def _run_json(s: RunSummary) -> dict[str, Any]:
    """A run as ``runs --json`` and ``status --json`` give it."""
    b = s.best
    return {"run_id": s.run_id, "status": s.status, "robot": s.meta.get("robot"),
            "task": s.meta.get("task"), "evaluations": s.evaluations,
            "generations": s.generations, "not_ok": s.failures,
            "ledger_fault": s.fault,
            "best": None if b is None else {
                "candidate_id": b.get("candidate_id"), "status": b.get("status"),
                "score": b.get("score"), **summary_fields(b.get("terms") or {}),
                "summary": _figures(b)}}


def _campaign_json(c: CampaignProgress) -> dict[str, Any]:
    """A campaign's progress as ``runs --json`` gives it (in each of its runs)."""
    return {"id": c.id, "name": c.name, "runs": len(c.runs), "runs_finished": c.finished,
            "runs_not_started": list(c.not_started), "evaluations": c.evaluations,
            "budget": c.budget}


def _grouped(summaries: list[RunSummary]) -> list[tuple[CampaignProgress | None,
                                                        list[RunSummary]]]:
    """The runs by campaign (each campaign where its first run is listed, its runs in
    its file's order), a run in none as a group of its own."""
    of = {s.run_id: c for c in campaigns(summaries) for s in c.members}
    out: list[tuple[CampaignProgress | None, list[RunSummary]]] = []
    shown: set[str] = set()
    for s in summaries:
        c = of.get(s.run_id)
        if c is None:
            out.append((None, [s]))
        elif c.id not in shown:
            shown.add(c.id)
            out.append((c, list(c.members)))
    return out


@user_errors
def runs(store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """Every run in the store with its status and its best in physical units.

    The runs of a campaign are listed together, under a line with its progress (runs
    finished of its runs, evaluations done of its budget)."""
    summaries = all_runs(existing_root(store))
    groups = _grouped(summaries)
    if as_json:
        typer.echo(json.dumps([{**_run_json(s),
                                "campaign": None if c is None else _campaign_json(c)}
                               for c, members in groups for s in members], indent=2))
        return
    width = max((len(s.run_id) for s in summaries), default=0) + 112
    if console.width < width:  # a table this narrow wraps every cell: one line per run
        for c, members in groups:
            if c is not None:
                console.print(c.line(), highlight=False, markup=False, soft_wrap=True)
            for s in members:
                b = s.best or {}
                console.print(f"{'  ' if c else ''}{s.run_id}  {s.status}  "
                              f"{s.meta.get('robot', '?')} {s.meta.get('task', '?')}  "
                              f"{s.evaluations} evaluations  best "
                              f"{_figures(s.best) if s.best else '—'} (score "
                              f"{fmt_score(b.get('score'))})", highlight=False, markup=False,
                              soft_wrap=True)
        return
    t = Table(Column("run", no_wrap=True), Column("status", no_wrap=True), "robot", "task",
              "evals", Column("best", ratio=1), Column("score", no_wrap=True))
    for c, members in groups:
        if c is not None:
            budget = "" if c.budget is None else f"/{c.budget}"
            t.add_row(Text(f"campaign {c.name}", style="bold"),
                      f"{c.finished}/{len(c.runs)} runs finished", "", "",
                      f"{c.evaluations}{budget}", c.unfinished(), "")
        for s in members:
            b = s.best or {}
            t.add_row(("  " if c else "") + s.run_id, s.status, str(s.meta.get("robot", "?")),
                      str(s.meta.get("task", "?")), str(s.evaluations),
                      _figures(s.best) if s.best else "—", fmt_score(b.get("score")),
                      end_section=c is not None and s is members[-1])
    console.print(t)


@user_errors
def status(run: RunArg, store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """A run's progress: generations, the best so far in physical units, failures."""
    root = existing_root(store)
    s = summarize(root, resolve_run(root, run))
    _warn_fault(s)
    so_far = s.best_by_generation()
    if as_json:
        gens = [{"generation": k, **g, "best_so_far": None if b is None else {
                    "candidate_id": b.get("candidate_id"), "score": b.get("score"),
                    **summary_fields(b.get("terms") or {})}}
                for k, (g, b) in enumerate(zip(s.history, so_far, strict=True), start=1)]
        typer.echo(json.dumps({**_run_json(s), "generations": gens,
                               "worker_time": timing.worker_time(s.evals)}, indent=2,
                              default=str))
        return
    console.print(f"[bold]{s.run_id}[/]: {s.status}, {s.evaluations} evaluations in "
                  f"{s.generations} generations, {s.failures} not ok", highlight=False)
    label = headline((s.best or {}).get("terms") or {})
    t = Table("generation", "run", "regime", "λ", "σ", f"best so far ({label[0]}, {label[1]})",
              "best so far score", "generation best", "median")
    first = max(1, s.generations - 14)
    for k in range(first, s.generations + 1):
        g, b = s.history[k - 1], so_far[k - 1]
        t.add_row(str(k), _fmt(g.get("run")), str(g.get("regime")), _fmt(g.get("popsize")),
                  _fmt(g.get("sigma")), _headline(b), _fmt(g.get("best_f")),
                  _fmt(g.get("generation_best")), _fmt(g.get("generation_median")))
    console.print(t)
    if s.best is not None:
        console.print(f"best: {s.best['candidate_id']}: {_figures(s.best)} (score "
                      f"{fmt_score(s.best['score'])})", highlight=False)
    for line in _worker_time_lines(timing.worker_time(s.evals)):
        console.print(line, highlight=False)


def _worker_time_lines(wt: dict[str, Any] | None) -> list[str]:
    """``status``'s two lines of :func:`services.analysis.timing.worker_time`."""
    if wt is None:
        return []
    parts = ", ".join(f"{k} {v:.1%}" for k, v in wt["shares"].items()
                      if v or k != "unsplit")
    unsplit = " (unsplit: timed out or raised)" if wt["shares"]["unsplit"] else ""
    none = (f", {wt['without_timings']} more without timings" if wt["without_timings"]
            else "")
    statuses = ", ".join(
        f"{name} {b['count']} (median {b['median_s']:.2f} s, p90 {b['p90_s']:.2f} s, "
        f"{b['share']:.1%})" for name, b in wt["by_status"].items())
    crawl = f" ({timing.CRAWLING})" if "crawling" in wt["by_status"] else ""
    return [f"worker time: {wt['worker_s']:.1f} s in {wt['evaluations']} evaluations"
            f"{none}: {parts}{unsplit}", f"by status{crawl}: {statuses}"]


def parameter_rows(s: RunSummary) -> list[tuple[str, float, str, str]]:
    """(name, value, unit, meaning) of every parameter of the run's best."""
    assert s.best is not None
    return parameter_table(str(s.meta.get("robot")), s.best.get("params", {}))


def _toml(value: Any) -> str:
    """A setting as ``--sim-set`` reads it back (every digit of a float)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def simulation_args(table: dict[str, Any]) -> list[str]:
    """The ``legbots evaluate`` options giving a run's ``[simulation]`` table: each
    setting that differs from the defaults (``--no-backlash``, ``--sim-set KEY=VALUE``)."""
    from legbots_core.experiment.model import simulation_dict  # loads the simulation
    from legbots_core.sim.episode import SimSettings

    defaults = simulation_dict(SimSettings())
    args = ["--no-backlash"] if table.get("backlash", True) is False else []
    for k, v in table.items():
        if k == "servo" and isinstance(v, dict):
            args += [a for sk, sv in v.items() if defaults["servo"].get(sk) != sv
                     for a in ("--sim-set", f"servo.{sk}={_toml(sv)}")]
        elif k != "backlash" and defaults.get(k) != v:
            args += ["--sim-set", f"{k}={_toml(v)}"]
    return args


def replay_command(s: RunSummary) -> list[str]:
    """The ``legbots evaluate`` command that re-simulates the best evaluation."""
    assert s.best is not None
    exp = s.meta.get("experiment", {})
    robot_names = set(s.meta.get("robot_params") or [])
    task = exp.get("task", {})
    args = ["legbots", "evaluate", str(s.meta.get("robot", "?")),
            "--task", str(s.meta.get("task", "walk"))]
    if task.get("duration_s") is not None:
        args += ["--duration", f"{task['duration_s']:g}"]
    args += simulation_args(exp.get("simulation", {}))
    if s.best.get("seed") is not None:
        args += ["--seed", str(s.best["seed"])]
    for k, v in s.best.get("params", {}).items():
        flag = "--set" if k in robot_names else "--gait-set"
        args += [flag, f"{k}={float(v)!r}"]  # every digit: the command gives the run's score
    return args


def front_sizes(s: RunSummary, f: Front) -> list[float | None]:
    """Each front point's Σ of the robot's morphology parameters, mm (the paper's robot
    size, as ``legbots analyze`` draws it along the front); the robot file read once."""
    from services.analysis.tables import robot_size, run_info  # the corpus: only here

    info = run_info(s)
    return [robot_size(info, r) for r, _ in f.points]


def front_json(s: RunSummary, f: Front) -> dict[str, Any]:
    """The front, JSON-native: objectives (name, label, sense) and points."""
    return {"objectives": [{"name": o.name, "label": o.label, "sense": o.sense}
                           for o in f.objectives],
            "points": [{"candidate_id": r.get("candidate_id"), "status": r.get("status"),
                        "score": r.get("score"), "robot_size_mm": size,
                        **{o.name: v for o, v in zip(f.objectives, vals, strict=True)}}
                       for (r, vals), size in zip(f.points, front_sizes(s, f), strict=True)]}


def print_front(s: RunSummary, f: Front) -> None:
    """The front as a table, by the first objective."""
    console.print(f"Pareto front over {', '.join(o.name for o in f.objectives)}: "
                  f"{len(f.points)} of {s.evaluations} evaluations (a point is on it when "
                  "no other is as good in every objective and better in one)", highlight=False)
    ids = [str(r.get("candidate_id")) for r, _ in f.points]
    # Whole at any width: an id is what a reader copies (replay, export); the numbers wrap.
    t = Table(Column("candidate", no_wrap=True, min_width=max(map(len, ids), default=9)),
              *(f"{o.label} {'↑' if o.sense == 'max' else '↓'}" for o in f.objectives),
              "robot size (mm)", Column("score", no_wrap=True))
    for cid, (r, vals), size in zip(ids, f.points, front_sizes(s, f), strict=True):
        t.add_row(cid, *(_fmt(v) for v in vals),
                  "—" if size is None else f"{size:.0f}", fmt_score(r.get("score")))
    console.print(t)


FrontOpt = Annotated[str | None, typer.Option(
    "--front", help="List the Pareto front over these objectives, comma-separated "
    "(walk: distance, speed, energy; checkpoints: speed, time, energy). Default: the run's "
    "own objectives, if it searched several.")]


@user_errors
def best(run: RunArg, store: StoreOpt = None,
         as_json: JsonOpt = False, front_of: FrontOpt = None) -> None:
    """The best evaluation of a run: parameters, score terms, commands to replay and export; the Pareto front of a multi-objective run."""  # noqa: E501 (typer's help: one paragraph)
    root = existing_root(store)
    run = resolve_run(root, run)
    s = summarize(root, run)
    _warn_fault(s)
    if s.best is None:
        raise LegbotsError(f"run {run!r} has no scored evaluation yet")
    names = [n.strip() for n in front_of.split(",") if n.strip()] if front_of else None
    pareto = front(s, names) if names or len(s.objectives) > 1 else None
    b = s.best
    robot_names = set(s.meta.get("robot_params") or [])
    robot_vals = {k: v for k, v in b.get("params", {}).items() if k in robot_names}
    cmd = replay_command(s)
    export = ["legbots", "corpus", "export", str(s.meta.get("robot", "?")), "--out",
              f"{run}-best"] + [a for k, v in robot_vals.items()
                                for a in ("--set", f"{k}={v:g}")]
    if as_json:
        units = {k: {"unit": u, "meaning": d} for k, _, u, d in parameter_rows(s)}
        typer.echo(json.dumps({"run_id": run, "status": s.status, "best": b,
                               "summary": _figures(b), "parameters": units,
                               "replay": shlex.join(cmd), "export": shlex.join(export),
                               **({} if pareto is None else {"front": front_json(s, pareto)})},
                              indent=2))
        return
    console.print(f"[bold]{run}[/] best evaluation {b['candidate_id']}: score "
                  f"{_fmt(b['score'])} ({b.get('status')})", highlight=False)
    console.print(f"  {_figures(b)}", highlight=False)
    t = Table("parameter", "value", "unit", "meaning")
    for k, v, unit, doc in parameter_rows(s):
        t.add_row(k + (" (robot)" if k in robot_names else ""), f"{v:.6g}", unit, doc)
    console.print(t)
    t = Table("term", "value", "unit")
    for k, v in b.get("terms", {}).items():
        t.add_row(k, _fmt(v), term_unit(k))
    console.print(t)
    console.print("replay it:  " + shlex.join(cmd), highlight=False, soft_wrap=True)
    console.print("export it:  " + shlex.join(export), highlight=False, soft_wrap=True)
    if pareto is not None:
        print_front(s, pareto)
