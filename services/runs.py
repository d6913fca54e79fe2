"""Run summaries read from the ledgers (for ``legbots runs``, ``status``, ``best``)."""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from legbots_core.errors import LegbotsError
from legbots_core.objectives import Family, Objective, minimized, objectives_of, pareto_front
from store import ledger as ledgers
from store.ledger import LedgerRoot
from store.ledger_chain import Verified


@dataclass(frozen=True)
class RunSummary:
    """One run as its ledger tells it.

    Attributes:
        run_id: the run's id.
        status: ``finished``, ``running`` (its writer holds the lock or lease) or ``stopped``
            (resumable: submit the same experiment again).
        evaluations: evaluations recorded.
        generations: generations told.
        best: the best evaluation record, or None.
        meta: the run's ``run`` record (experiment, robot, task; a continued run's last).
        failures: evaluations whose status was not ok.
        history: every generation's statistics, in order.
        fault: where and why the ledger's digest chain does not hold (None if it does);
            the summary then reads every record as it stands, trusted or not.
        evals: every evaluation record, in ledger order.
        objectives: the objectives a multi-objective run searched (``[task] objectives``;
            empty for a run of one score).
    """

    run_id: str
    status: str
    evaluations: int
    generations: int
    best: dict[str, Any] | None
    meta: dict[str, Any] = field(default_factory=dict)
    failures: int = 0
    history: tuple[dict[str, Any], ...] = ()
    fault: str | None = None
    evals: tuple[dict[str, Any], ...] = ()
    objectives: tuple[str, ...] = ()

    def best_by_generation(self) -> list[dict[str, Any] | None]:
        """The best evaluation so far after each told generation (index k: after k + 1
        generations; None while nothing has a score)."""
        out: list[dict[str, Any] | None] = []
        best: dict[str, Any] | None = None
        by_gen: dict[int, list[dict[str, Any]]] = {}
        for r in self.evals:
            by_gen.setdefault(int(r.get("generation") or 0), []).append(r)
        for g in range(self.generations):
            for r in by_gen.get(g, []):
                if _scored(r) and (best is None or r["score"] < best["score"]):
                    best = r
            out.append(best)
        return out


def _scored(r: dict[str, Any]) -> bool:
    return isinstance(r.get("score"), int | float) and math.isfinite(r["score"])


def resolve_run(root: LedgerRoot, text: str) -> str:
    """The run id that ``text`` names: the id itself, or the one run id it begins.

    Raises:
        LegbotsError: no run begins with ``text`` (with the closest ids, if any), or
            several do (naming them).
    """
    known = ledgers.runs(root)
    if text in known:
        return text
    matches = [r for r in known if r.startswith(text)] if text else []
    if len(matches) == 1:
        return matches[0]
    where = getattr(root, "url", root)
    if matches:
        shown = ", ".join(matches[:5]) + (f" and {len(matches) - 5} more" if len(matches) > 5
                                         else "")
        raise LegbotsError(f"run {text!r} is ambiguous in {where}: {shown} begin with it")
    close = difflib.get_close_matches(text, known, n=3, cutoff=0.5)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    raise LegbotsError(f"no run {text!r} in {where}{hint}; `legbots runs` lists "
                       f"{len(known)} run(s)")


def summarize(root: LedgerRoot, run_id: str,
              got: Verified | None = None) -> RunSummary:
    """Read one run's ledger (``got``: its verified read, when the caller has it).

    Raises:
        LedgerError: no such run.
    """
    got = ledgers.verify(root, run_id) if got is None else got
    recs = got.records if got.fault is None else ledgers.read(root, run_id).records
    evals = [r for r in recs if r.get("type") == "evaluation"]
    gens = [r for r in recs if r.get("type") == "generation"]
    # A continued run (``legbots submit --continue``) has a ``run`` record for each
    # budget: the last says what the run is now, and only a ``finished`` after it counts.
    starts = [i for i, r in enumerate(recs) if r.get("type") == "run"]
    meta = recs[starts[-1]] if starts \
        else next((r for r in recs if r.get("type") == "problem"), {})
    finished = any(r.get("type") == "finished" for r in recs[starts[-1] if starts else 0:])
    scored = [r for r in evals if _scored(r)]
    best = min(scored, key=lambda r: r["score"]) if scored else None
    status = ("finished" if finished else
              "running" if ledgers.writer_active(root, run_id) else "stopped")
    problem = next((r for r in recs if r.get("type") == "problem"), {})
    objectives = tuple(problem.get("objectives") or ())
    return RunSummary(run_id, status, len(evals), len(gens), best, meta,
                      sum(1 for r in evals if r.get("status") != "ok"),
                      tuple(g.get("stats", {}) for g in gens),
                      None if got.fault is None else str(got.fault), tuple(evals), objectives)


@dataclass(frozen=True)
class Front:
    """The Pareto front of a run's evaluations.

    Attributes:
        objectives: the objectives, in order.
        points: (evaluation record, natural values (each in its unit and sense)) of every
            evaluation on the front, by the first objective, best first; failures (dominated
            by every ok evaluation) only when nothing is ok.
        evaluated: (record, natural values) of every ok evaluation (for figures).
    """

    objectives: tuple[Objective, ...]
    points: tuple[tuple[dict[str, Any], tuple[float | None, ...]], ...]
    evaluated: tuple[tuple[dict[str, Any], tuple[float | None, ...]], ...]


def front(s: RunSummary, names: Sequence[str] | None = None) -> Front:
    """The front of ``s`` over ``names`` (default: the run's own objectives).

    Raises:
        LegbotsError: the run has no objectives and none are given, or one is unknown for
            its task (ObjectiveError).
    """
    names = tuple(names or s.objectives)
    if len(names) < 2:
        raise LegbotsError(f"run {s.run_id} searched one score, not a front: name two or more "
                           "objectives (e.g. distance,energy)")
    # the task's family from its name (no simulation imported: `legbots runs` stays light)
    family: Family = "checkpoints" if str(s.meta.get("task") or "").startswith(
        "checkpoints") else "walk"
    objs = objectives_of(family, names)
    recs = [r for r in s.evals if _scored(r) or r.get("status") != "ok"]
    vectors = [minimized(objs, str(r.get("status") or "failed"),
                         float(r["score"]) if _scored(r) else math.nan,
                         r.get("terms") or {}) for r in recs]
    on = sorted(pareto_front(vectors), key=lambda i: vectors[i])
    ok = [(r, tuple(o.natural(r.get("terms") or {}) for o in objs)) for r in recs
          if r.get("status") == "ok"]
    return Front(objs, tuple((recs[i], tuple(o.natural(recs[i].get("terms") or {})
                                             for o in objs)) for i in on), tuple(ok))


def all_runs(root: LedgerRoot) -> list[RunSummary]:
    """Every run under ``root``."""
    return [summarize(root, r) for r in ledgers.runs(root)]


@dataclass(frozen=True)
class CampaignProgress:
    """How far a campaign is, from the ``campaign`` field of its runs' ``run`` records
    (``legbots submit CAMPAIGN.toml`` writes it; a run without it belongs to none).

    Attributes:
        id: the campaign's id (its name and a digest of its run ids).
        name: its ``[campaign] name``.
        runs: every run id of the campaign, in its file's order, begun or not.
        members: the summaries of its runs that have a ledger, in ``runs``' order.
        budget: the sum of its runs' ``budget.max_evaluations`` (None if one is unbounded).
    """

    id: str
    name: str
    runs: tuple[str, ...]
    members: tuple[RunSummary, ...]
    budget: int | None

    @property
    def finished(self) -> int:
        """Runs finished."""
        return sum(1 for s in self.members if s.status == "finished")

    @property
    def evaluations(self) -> int:
        """Evaluations recorded by all its runs."""
        return sum(s.evaluations for s in self.members)

    @property
    def not_started(self) -> tuple[str, ...]:
        """Its runs without a ledger yet."""
        begun = {s.run_id for s in self.members}
        return tuple(r for r in self.runs if r not in begun)

    def unfinished(self) -> str:
        """How its unfinished runs stand: ``1 running, 2 not started`` ('' if none)."""
        running = sum(1 for s in self.members if s.status == "running")
        stopped = sum(1 for s in self.members if s.status == "stopped")
        return ", ".join(f"{n} {what}" for n, what in ((running, "running"),
                                                        (stopped, "stopped"),
                                                        (len(self.not_started), "not started"))
                         if n)

    def line(self) -> str:
        """``campaign NAME: F/T runs finished (...), E/B evaluations``."""
        rest = self.unfinished()
        budget = "" if self.budget is None else f"/{self.budget}"
        return (f"campaign {self.name}: {self.finished}/{len(self.runs)} runs finished"
                f"{f' ({rest})' if rest else ''}, {self.evaluations}{budget} evaluations")


def campaigns(summaries: list[RunSummary]) -> list[CampaignProgress]:
    """The campaigns the runs belong to, in the order their first run is listed; a run
    whose ``run`` record has no ``campaign`` (an experiment file's, or a ledger from
    before campaigns were recorded) is in none."""
    found: dict[str, tuple[dict[str, Any], list[RunSummary]]] = {}
    for s in summaries:
        c = s.meta.get("campaign")
        if isinstance(c, dict) and isinstance(c.get("id"), str) \
                and isinstance(c.get("runs"), dict):
            found.setdefault(c["id"], (c, []))[1].append(s)
    out = []
    for cid, (c, members) in found.items():
        runs = tuple(str(r) for r in c["runs"])
        budgets = list(c["runs"].values())
        order = {r: k for k, r in enumerate(runs)}
        inside = sorted((s for s in members if s.run_id in order),
                        key=lambda s: order[s.run_id])
        total = sum(budgets) if all(isinstance(b, int) for b in budgets) else None
        out.append(CampaignProgress(cid, str(c.get("name", cid)), runs, tuple(inside), total))
    return out
