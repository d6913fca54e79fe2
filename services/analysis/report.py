"""``legbots analyze``: runs (or a campaign) into one self-contained HTML report.

``OUT/index.html`` embeds every figure (base64 PNG, no script, no external file) and
links each figure's data, ``OUT/data/<run>/<table>.csv`` and
``OUT/data/campaign/<claim>.csv``. The re-simulated best of each run is kept as
``OUT/data/<run>/best.zarr`` and read back by the next analysis into the same
directory.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from legbots_core.errors import LegbotsError
from legbots_core.experiment.campaign import load_runs
from legbots_core.experiment.model import run_id
from services.analysis import figures, timing
from services.analysis import trajectory as traj
from services.analysis.claims import NOT_REPRODUCED, REPRODUCED, Claim, all_claims
from services.analysis.tables import (
    DataTable,
    RunInfo,
    best_per_generation,
    evaluations,
    generations,
    pareto_table,
    run_info,
    top_evaluations,
    worker_time,
)
from services.quantities import fmt_score, outcome, parameter_table
from services.runs import front, summarize
from store import ledger as ledgers
from store.ledger import LedgerRoot


def select_runs(root: LedgerRoot, names: Sequence[str]) -> list[str]:
    """The run ids named: run ids, campaign names (every run ``<name>-...``) or campaign
    and experiment files (their runs).

    Raises:
        LegbotsError: a name that is none of these (or whose runs are not in the store).
    """
    present = ledgers.runs(root)
    out: list[str] = []
    for name in names:
        if name in present:
            found = [name]
        elif name.endswith(".toml") and Path(name).is_file():
            ids = [run_id(r.experiment) for r in load_runs(name)]
            found = [i for i in ids if i in present]
            if not found:
                raise LegbotsError(f"none of the {len(ids)} run(s) of {name} is in the store "
                                   "(submit it first, or pass --store)")
        else:
            found = [r for r in present if r.startswith(f"{name}-")]
            if not found:
                raise LegbotsError(f"no run or campaign named {name!r} in the store (see "
                                   "`legbots runs`)")
        out += [r for r in found if r not in out]
    return out


@dataclass
class Section:
    """One run's part of the report."""

    info: RunInfo
    figures: list[tuple[str, str, bytes | None, DataTable | None]] = field(default_factory=list)
    note: str = ""
    tables: tuple[DataTable, ...] = ()


def _img(png: bytes | None) -> str:
    if png is None:
        return "<p><em>no data</em></p>"
    return (f'<img alt="figure" src="data:image/png;base64,'
            f'{base64.b64encode(png).decode()}">')


def _esc(s: object) -> str:
    return html.escape(str(s))


def _fig(title: str, caption: str, png: bytes | None, csv: str | None) -> str:
    link = f' <a href="{_esc(csv)}">data (CSV)</a>' if csv else ""
    return (f"<figure><h4>{_esc(title)}</h4>{_img(png)}<figcaption>{_esc(caption)}{link}"
            "</figcaption></figure>")


def _table_html(t: DataTable) -> str:
    def cell(v: object) -> str:
        if isinstance(v, float):
            return "—" if not math.isfinite(v) else f"{v:.4g}"
        return "—" if v is None else _esc(v)

    head = "".join(f"<th>{_esc(c)}</th>" for c in t.columns)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in t.rows)
    return f"<table><tr>{head}</tr>{body}</table>"


STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
figure{margin:1em 0;border-top:1px solid #ddd;padding-top:.5em}img{max-width:100%}
figcaption{font-size:.9em;color:#444}table{border-collapse:collapse;font-size:.85em}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
.reproduced{color:#1b7f3b;font-weight:bold}.not{color:#b3261e;font-weight:bold}
.few{color:#8a6d00;font-weight:bold}"""


def _verdict_class(v: str) -> str:
    return "reproduced" if v == REPRODUCED else "not" if v == NOT_REPRODUCED else "few"


def analyze(root: LedgerRoot, store: str | None, names: Sequence[str], out: Path,
            simulate_best: bool = True, recordings: tuple[Path, ...] = (),
            echo: Callable[[str], None] = print) -> Path:
    """Write the report of the runs ``names`` into ``out``; returns ``out/index.html``.

    Raises:
        LegbotsError: a name that is no run or campaign; a run whose robot cannot be loaded.
    """
    ids = select_runs(root, names)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    infos = [run_info(summarize(root, r)) for r in ids]
    sections = []
    for info in infos:
        echo(f"{info.run_id}: {info.summary.evaluations} evaluations")
        sections.append(_section(root, store, info, data, simulate_best, recordings))
    claims = all_claims(infos)
    (data / "campaign").mkdir(parents=True, exist_ok=True)
    for c in claims:
        c.table.write_csv(data / "campaign" / f"{c.table.name}.csv")
    page = out / "index.html"
    page.write_text(_page(", ".join(names), infos, claims, sections, out), encoding="utf-8")
    return page


def _section(root: LedgerRoot, store: str | None, info: RunInfo, data: Path,
             simulate_best: bool, recordings: tuple[Path, ...]) -> Section:
    d = data / info.run_id
    d.mkdir(parents=True, exist_ok=True)
    sec = Section(info)
    ev, gens = evaluations(info), generations(info)
    bp, top = best_per_generation(info), top_evaluations(info)
    quantity = ev.columns[6].removeprefix("best_so_far_")
    sec.tables = worker_time(info)
    for t in (ev, gens, bp, top, *sec.tables):
        t.write_csv(d / f"{t.name}.csv")
    sec.figures += [
        ("convergence", "score of every evaluation, the best so far and each generation's "
         "median against evaluations (log); dotted lines: restarts and their regime; below, "
         "the best so far in physical units", figures.convergence(ev, gens, quantity) if ev.rows
         else None, ev),
        ("σ and population", "CMA-ES step size in the normalized box and population size "
         "per generation", figures.sigma_population(gens) if gens.rows else None, gens),
        ("status by generation", "evaluations of each status per generation (failure "
         "rate in the CSV)", figures.failures(gens) if gens.rows else None, gens),
        ("best per generation", "normalized parameters (0: the parameter's minimum, 1: its "
         "maximum) of each generation's best", figures.best_parameters(bp) if bp.rows
         else None, bp),
        ("parallel coordinates", "normalized parameters of the top evaluations",
         figures.parallel(top) if top.rows else None, top)]
    if len(info.summary.objectives) > 1:  # a multi-objective run: its front
        on_front = front(info.summary)
        pf = pareto_table(info, on_front)
        pf.write_csv(d / f"{pf.name}.csv")
        labels = [o.label for o in on_front.objectives]
        sec.figures.append((
            "Pareto front", f"{labels[0]} against {labels[1]} of every ok evaluation; the "
            "front (no evaluation as good in every objective and better in one) coloured by "
            "the robot size, the sum of its morphology parameters",
            figures.pareto(pf, labels) if pf.rows else None, pf))
    if not simulate_best:
        sec.note = "best evaluation not re-simulated (--no-simulate)"
        return sec
    try:
        b = traj.best_trajectory(_records(root, info.run_id), info.run_id, store,
                                 d / "best.zarr", recordings)
    except LegbotsError as e:
        sec.note = f"best evaluation not drawn: {e}"
        return sec
    same = ("its score is the ledger's, bit for bit" if b.faithful else
            f"its score {fmt_score(b.score)} DIFFERS from the ledger's "
            f"{fmt_score(b.ledger_score)}")
    sec.note = f"best evaluation {b.candidate} ({b.source}): {same}"
    g, j, p, f = (traj.gait_table(b), traj.joints_table(b), traj.path_table(b),
                  traj.feet_table(b))
    for t in (g, j, p, f):
        t.write_csv(d / f"{t.name}.csv")
    sec.figures += [
        ("gait diagram", "stance (foot on the ground) of each leg against time",
         figures.gait_diagram(g), g),
        ("joint angles", "each joint's measured angle against its target",
         figures.joints(j, b.leg_joints, b.joint_names), j),
        ("body path", "the base on the ground relative to its first position"
         + (", with the waypoints and their 100 mm radius" if b.task.startswith("checkpoints")
            else ""), figures.body_path(p, b.task.startswith("checkpoints")), p),
        ("foot loci", "every foot tip in the body frame", figures.foot_loci(f), f)]
    return sec


def _records(root: LedgerRoot, run: str) -> tuple[dict[str, object], ...]:
    got = ledgers.verify(root, run)
    return got.records if got.fault is None else ledgers.read(root, run).records


def _page(title: str, infos: list[RunInfo], claims: list[Claim], sections: list[Section],
          out: Path) -> str:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>legbots analyze: "
             f"{_esc(title)}</title><style>{STYLE}</style></head><body>",
             f"<h1>legbots analyze: {_esc(title)}</h1>",
             f"<p>{len(infos)} run(s). Quantities: distance x (mm, forward along +X), speed "
             "(mm/s), energy Σ|τ|·Δt (N·m·s), contact impulse C of self-collisions and "
             "non-foot ground contacts (N·s), waypoints reached; the minimized score beside "
             "them.</p>", "<h2>Runs</h2>", _runs_table(infos),
             "<h2>The paper's §6 on these runs</h2>"]
    for k, c in enumerate(claims, start=1):
        csv = f"data/campaign/{c.table.name}.csv"
        parts.append(f"<section><h3>{k}. {_esc(c.title)}: <span class='"
                     f"{_verdict_class(c.verdict)}'>{_esc(c.verdict)}</span></h3>"
                     f"<p><b>paper:</b> {_esc(c.paper)}<br><b>measured:</b> {_esc(c.measured)}"
                     f"<br><b>rule:</b> {_esc(c.rule)}</p>")
        parts.append(_fig(c.title, f"{len(c.table.rows)} row(s)", figures.claim_figure(c), csv))
        if c.key == "claim6_corpus" and c.table.rows:
            parts.append(_table_html(c.table))
        parts.append("</section>")
    for s in sections:
        i = s.info
        b = i.summary.best
        best = "—" if b is None else outcome(str(b.get("status")), b.get("terms") or {},
                                             b.get("score"), b.get("error"))
        parts.append(f"<h2 id='{_esc(i.run_id)}'>{_esc(i.run_id)}</h2><p>{_esc(i.robot)}, "
                     f"{_esc(i.task)}{', low frequency' if i.low_frequency else ''}; "
                     f"{i.summary.status}, {i.summary.evaluations} evaluations in "
                     f"{i.summary.generations} generations, {i.summary.failures} not ok; best: "
                     f"{_esc(best)}</p><p>{_esc(s.note)}</p>")
        if b is not None and b.get("params"):
            rows = tuple(parameter_table(i.robot, b["params"]))
            parts.append("<details><summary>the best's parameters</summary>" + _table_html(
                DataTable("parameters", ("parameter", "value", "unit", "meaning"), rows))
                + "</details>")
        if any(t.rows for t in s.tables):
            links = " ".join(f'<a href="data/{_esc(i.run_id)}/{t.name}.csv">{t.name}.csv</a>'
                             for t in s.tables)
            parts.append("<details><summary>worker time: the evaluators' calls by part and "
                         f"by status ({timing.CRAWLING})</summary>"
                         + "".join(_table_html(t) for t in s.tables if t.rows)
                         + f"<p>{links}</p></details>")
        for title, caption, png, table in s.figures:
            link = None if table is None else f"data/{i.run_id}/{table.name}.csv"
            parts.append(_fig(title, caption, png, link))
    parts.append("</body></html>")
    return "\n".join(parts)


def _runs_table(infos: list[RunInfo]) -> str:
    rows = []
    for i in infos:
        b = i.summary.best
        best = "—" if b is None else outcome(str(b.get("status")), b.get("terms") or {},
                                             b.get("score"), b.get("error"))
        rows.append((f"<a href='#{_esc(i.run_id)}'>{_esc(i.run_id)}</a>", _esc(i.robot),
                     _esc(i.task) + (" (low frequency)" if i.low_frequency else ""),
                     _esc(i.summary.status), str(i.summary.evaluations), _esc(best)))
    head = "".join(f"<th>{h}</th>" for h in ("run", "robot", "task", "status", "evaluations",
                                            "best"))
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"
