"""A run continued with a larger evaluation budget (``legbots submit --continue``).

A run id names the whole experiment, budget included: an unchanged experiment keeps its
id and its ledger, and a finished run's ledger holds exactly what that budget gave. An
experiment that differs from a run's only in a larger ``budget.max_evaluations`` (the
same :func:`~legbots_core.experiment.model.lineage`) is a run of its own id, and
``--continue`` starts it from that run instead of from scratch: its ledger is written
with the earlier run's records (evaluations, generations, the run and problem records:
re-sealed into a chain of its own; the earlier checkpoint records are left out, their
blobs are the earlier run's), then a ``run`` record of the new experiment whose
``continues`` names the run, its budget and the generations it had told, then the
strategy of the earlier run's last checkpoint with its budget raised
(``extend_budget`` of the strategy, :mod:`legbots_core.strategy.base`). The coordinator then
resumes it like any run. The earlier run's ledger is not touched.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from legbots_core.errors import LegbotsError
from legbots_core.experiment.model import Experiment, lineage
from legbots_core.experiment.parse import parse_mapping
from legbots_core.strategy.registry import new_strategy
from legbots_core.strategy.settings import StrategySettings
from services.coordinator import Problem, restore_strategy, run_record
from services.runs import RunSummary, summarize
from store import ledger as ledgers
from store.ledger import LedgerRoot
from store.ledger_chain import SEALS


def budget_of(s: RunSummary) -> int | None:
    """The evaluation budget of the experiment a run's ledger records (None: none, or a
    ledger without its experiment)."""
    exp = s.meta.get("experiment")
    budget = exp.get("budget", {}).get("max_evaluations") if isinstance(exp, Mapping) else None
    return int(budget) if isinstance(budget, int) else None


def predecessor(root: LedgerRoot, exp: Experiment, rid: str) -> RunSummary | None:
    """The run ``exp`` can continue: the same experiment with a smaller evaluation budget
    (the largest such budget), or None."""
    budget = exp.budget.max_evaluations
    if budget is None:
        return None
    key = lineage(exp)
    found: tuple[int, RunSummary] | None = None
    for other in ledgers.runs(root):
        if other == rid or not other.startswith(f"{exp.name}-"):
            continue
        s = summarize(root, other)
        old = budget_of(s)
        if old is None or old >= budget or (found is not None and old <= found[0]):
            continue
        try:
            same = lineage(parse_mapping(s.meta["experiment"])) == key
        except LegbotsError:  # written by another schema: not this experiment's
            continue
        if same:
            found = (old, s)
    return None if found is None else found[1]


def continue_run(root: LedgerRoot, old: str, budget: int, rid: str,
                 settings: StrategySettings, problem: Problem, meta: Mapping[str, Any]
                 ) -> str | None:
    """Write the ledger of run ``rid`` (``settings``' larger budget) from run ``old``,
    whose budget was ``budget`` evaluations.

    Returns:
        Why the earlier run's strategy was rebuilt from its ledger (its checkpoint was
        missing or corrupt), or None.

    Raises:
        LegbotsError: the earlier run's ledger does not verify, or ``rid`` exists.
    """
    assert settings.max_evaluations is not None
    got = ledgers.verify(root, old)
    if got.fault is not None:
        raise LegbotsError(f"run {old}: ledger {got.fault}; it cannot be continued "
                           "(resubmit its own experiment with --repair-ledger first)")
    if ledgers.exists(root, rid):
        raise LegbotsError(f"run {rid} exists already: it is resumed, not continued")
    before = replace(settings, max_evaluations=budget)
    strategy, rebuilt = restore_strategy(root, old, before, problem, got.records)
    strategy = strategy or new_strategy(before)
    strategy.extend_budget(settings.max_evaluations)
    generations = sum(r.get("type") == "generation" for r in got.records)
    with ledgers.LedgerWriter(root, rid) as w:
        for r in got.records:
            if r.get("type") != "checkpoint":
                w.append(str(r["type"]), {k: v for k, v in r.items() if k not in SEALS})
        w.append("run", {**run_record(rid, problem, meta), "continues": {
            "run_id": old, "max_evaluations": budget, "generations": generations}})
        w.checkpoint("strategy", strategy.checkpoint())
    return rebuilt
