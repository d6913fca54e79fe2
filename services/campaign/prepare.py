"""Preparing runs, without Ray: the options, outcomes and reporter of a submission, and
the checks before a run (the experiment against its robot,
:func:`services.campaign.checks.check_run`; the ledger's chain and robot file of a
resumed run; a finished run answered from its ledger), and a finished run continued
with a larger budget (:mod:`services.campaign.extend`). See :mod:`services.campaign` for the phases.
"""

from __future__ import annotations

import hashlib
import math
import os
import shlex
import tomllib
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from legbots_core.errors import LegbotsError
from legbots_core.experiment.binding import SearchSpace, strategy_settings
from legbots_core.experiment.campaign import Run
from legbots_core.experiment.model import Experiment, run_id, simulation_dict, to_dict
from legbots_core.experiment.parse import read_text
from legbots_core.robot import RobotSpec
from legbots_core.robot.spec import spec_digest
from legbots_core.strategy.settings import StrategySettings
from services.campaign.checks import check_run
from services.campaign.extend import budget_of, continue_run, predecessor
from services.coordinator import Problem, Progress
from services.runs import RunSummary, summarize
from store import ledger as ledgers
from store.ledger_chain import Verified
from store.roots import FsspecRoot, LocalRoot, open_root

Root = LocalRoot | FsspecRoot


@dataclass(frozen=True)
class Options:
    """How to run (the options of ``legbots submit``).

    Attributes:
        store: store root (None: the experiment's, else ``$LEGBOTS_STORE`` or the default).
        restart: start afresh instead of resuming (the ledger is removed).
        repair_ledger: resume a ledger whose chain does not hold from the records before
            the first bad one.
        workers: evaluator actors (None: the experiment's).
        dashboard: start the embedded Ray's dashboard.
        dashboard_port: its port (None: 8265 when free, else a free one).
        stream: zenoh endpoint for viewers (None: the environment's, then the experiment's).
        extend: a run not begun continues the run of the same experiment with a smaller
            budget (``--continue``, :mod:`services.campaign.extend`).
    """

    store: str | None = None
    restart: bool = False
    repair_ledger: bool = False
    workers: int | None = None
    dashboard: bool = True
    dashboard_port: int | None = None
    stream: str | None = None
    extend: bool = False


WatchFn = Callable[[str, Progress], None]
"""Called with a run's id and its progress, after each evaluation and generation."""


class Reporter(Protocol):
    """Where orchestration tells the user what happens."""

    def note(self, text: str) -> None:
        """One line of plain text (a command in it must not be wrapped)."""

    def watch(self, runs: list[tuple[str, int | None]]) -> AbstractContextManager[WatchFn]:
        """The progress display of the runs (run id, evaluation budget) while they run:
        entered before the coordinators start, left when they stop."""


class SilentReporter:
    """A reporter that shows nothing (tests, benchmarks, programs)."""

    def __init__(self) -> None:
        self.notes: list[str] = []

    def note(self, text: str) -> None:
        """Keep the line (in :attr:`notes`)."""
        self.notes.append(text)

    @contextmanager
    def watch(self, runs: list[tuple[str, int | None]]) -> Iterator[WatchFn]:
        """No display."""
        yield lambda rid, p: None


@dataclass(frozen=True)
class Outcome:
    """How a run ended (or stood, when it had finished already).

    Attributes:
        run_id: the run.
        run_dir: its ledger's directory (or object prefix).
        store_flag: `` --store ROOT`` for follow-up commands ('' for the default store).
        best_score: the best score (inf: none).
        best_terms: the best's score terms.
        best_candidate: the best's candidate id.
        evaluations: evaluations the strategy was told.
        finished: the strategy finished.
        interrupted: stopped by Ctrl-C at a resumable point.
        resubmitted: finished before this submission (nothing was evaluated).
    """

    run_id: str
    run_dir: str
    store_flag: str
    best_score: float
    best_terms: dict[str, float] = field(default_factory=dict)
    best_candidate: str = ""
    evaluations: int = 0
    finished: bool = False
    interrupted: bool = False
    resubmitted: bool = False


def campaign_of(path: str | Path, runs: Sequence[Run]) -> dict[str, Any] | None:
    """The ``campaign`` field of the ``run`` record of each run of a campaign file (None
    for an experiment file): ``name`` (its ``[campaign] name``), ``id`` (the name and a
    digest of its run ids: the same campaign whatever its file's layout) and ``runs``
    (every run id of the campaign and its ``budget.max_evaluations``, None if unbounded),
    so that ``legbots runs`` counts the runs that have not started.

    ``path`` is read again only for the name: :func:`load_runs` has checked it.
    """
    table = tomllib.loads(read_text(path)).get("campaign")
    if not isinstance(table, dict):
        return None
    ids = [run_id(r.experiment) for r in runs]
    digest = hashlib.sha256("\n".join(sorted(ids)).encode()).hexdigest()[:12]
    name = str(table.get("name", Path(path).stem))
    return {"name": name, "id": f"{name}-{digest}",
            "runs": {rid: r.experiment.budget.max_evaluations
                     for rid, r in zip(ids, runs, strict=True)}}


class StartupInterrupted(Exception):
    """Ctrl-C before the run started (while Ray was starting): nothing was evaluated."""


def store_root(store: str | None, exp: Experiment) -> Root:
    """The root holding artifacts and run ledgers (a directory is created)."""
    root = open_root(store or exp.store_root)
    if root.local is not None:
        root.local.mkdir(parents=True, exist_ok=True)
    return root


def store_flag(root: Root) -> str:
    """`` --store ROOT`` for the follow-up commands printed, unless ``root`` is the one
    they open without it (``$LEGBOTS_STORE`` or the default)."""
    return "" if root.url == open_root(None).url else f" --store {shlex.quote(root.url)}"


def workers_of(exp: Experiment, override: int | None) -> int:
    """Evaluator actors for ``exp``: ``override``, else the experiment's (``auto``: the
    machine's CPUs)."""
    if override is not None:
        return max(1, override)
    if exp.workers == "auto":
        return max(1, os.cpu_count() or 1)
    return int(exp.workers)


def check_ledger(root: Root, rid: str, repair: bool,
                 reporter: Reporter) -> Verified | None:
    """Resume only from a ledger whose chain holds: refuse, or (``repair``) cut it back.

    Repairing copies the whole ledger aside and keeps the records before the first one
    that does not verify; the run goes on from there (what was cut is evaluated again).

    Returns:
        the verified ledger when its chain holds (None after a repair: read it again).

    Raises:
        LegbotsError: the chain does not hold and ``repair`` is false (one line: the
            ledger file and line, what is wrong, how to go on).
    """
    got = ledgers.verify(root, rid)
    fault = got.fault
    if fault is None:
        return got
    if not repair:
        raise LegbotsError(f"run {rid}: ledger {fault}; resubmit with --repair-ledger to "
                           f"resume from the {fault.seq} records before it (the ledger is "
                           "kept aside), or with --restart")
    with ledgers.LedgerWriter(root, rid, repair=True) as w:
        fault, aside = w.repaired or (fault, "")
    reporter.note(f"warning: run {rid}: ledger {fault}; resuming from the {fault.seq} "
                  f"records before it (the whole ledger was kept as {aside})")
    return None


def check_robot(s: RunSummary, robot: str, digest: str) -> None:
    """Resume only with the robot file the run started with (its :func:`spec_digest`).

    The run id names the robot, not what its file says: a run resumed after the file
    changed would mix two robots in one ledger and one search. A ledger from before
    runs recorded the digest is resumed as it is.

    Raises:
        LegbotsError: the run recorded another digest.
    """
    recorded = s.meta.get("robot_digest")
    if recorded is not None and recorded != digest:
        raise LegbotsError(f"run {s.run_id}: robot {robot}'s file changed since the run started "
                           f"(parameters, nodes or default gait: digest {digest[:12]}, the "
                           f"run has {str(recorded)[:12]}); resuming would mix two robots: "
                           "submit with --restart to start it afresh, or give the experiment "
                           "another name to keep both")


def finished_outcome(s: RunSummary, root: Root, run_path: str) -> Outcome | None:
    """The outcome of a finished run, from its ledger (None if the run is not finished).

    The run id holds the budget, so a finished run has nothing left to evaluate:
    submitting it again gives its result without starting Ray.
    """
    if s.status != "finished":
        return None
    best = s.best or {}
    return Outcome(s.run_id, str(run_path), store_flag(root), best.get("score", math.inf),
                   best.get("terms") or {}, best.get("candidate_id", ""), s.evaluations,
                   finished=True, resubmitted=True)


@dataclass(frozen=True)
class Prepared:
    """A run checked and ready to execute (what :func:`execute` needs).

    Attributes:
        run: the run of the file.
        run_id: its id.
        root: the store root of its ledger and artifacts.
        run_path: its ledger's directory (or object prefix).
        resumed: its ledger existed (the coordinator resumes from it).
        space: the search space.
        settings: the strategy settings.
        robot_digest: the robot file's digest (recorded in the ledger's first record).
        workers: evaluator actors asked for.
        campaign: the campaign it belongs to (:func:`campaign_of`; None: an experiment
            file's run), recorded in the ledger's first record.
    """

    run: Run
    run_id: str
    root: Root
    run_path: str
    resumed: bool
    space: SearchSpace
    settings: StrategySettings
    robot_digest: str
    workers: int
    campaign: dict[str, Any] | None = None

    @property
    def problem(self) -> Problem:
        """The search space and request template."""
        exp = self.experiment
        return Problem(exp.robot.ref, self.space, exp.task.name, exp.task.duration_s,
                       simulation_dict(exp.simulation), exp.seed, exp.task.objectives)

    @property
    def experiment(self) -> Experiment:
        """The run's experiment."""
        return self.run.experiment

    def meta(self) -> dict[str, Any]:
        """The ledger's first record (after the coordinator's own fields)."""
        space, exp = self.space, self.experiment
        meta = {"experiment": to_dict(exp), "source": exp.source,
                "robot_digest": self.robot_digest,
                "robot_params": list(space.morphology.names)
                + [n for n, _ in space.morphology_fixed]}
        return meta if self.campaign is None else {**meta, "campaign": self.campaign}


def prepare(run: Run, options: Options, reporter: Reporter,
            robots: dict[str, tuple[RobotSpec, int]] | None = None,
            campaign: dict[str, Any] | None = None) -> Prepared | Outcome:
    """Check one run and its ledger, without Ray: what to execute, or the outcome of a
    run that had finished already.

    Raises:
        LegbotsError: the experiment does not fit its robot, a ``--restart`` of a run
            that is running, a ledger that does not verify (without ``repair_ledger``),
            a robot file changed since the run started.
    """
    exp = run.experiment
    robots = {} if robots is None else robots
    space, _ = check_run(run, robots)
    robot_digest = spec_digest(robots[exp.robot.ref][0])
    settings = strategy_settings(exp, space)
    rid = run_id(exp)
    root = store_root(options.store, exp)
    run_path = ledgers.describe(root, rid)
    resumed = ledgers.exists(root, rid)
    if resumed and options.restart:
        if ledgers.writer_active(root, rid):
            raise LegbotsError(f"run {rid} is running (its ledger is locked): stop it "
                               "before --restart")
        ledgers.remove(root, rid)
        resumed = False
    if resumed:
        got = check_ledger(root, rid, options.repair_ledger, reporter)
        summary = summarize(root, rid, got)  # the chain's read serves both checks
        check_robot(summary, exp.robot.ref, robot_digest)
        done = finished_outcome(summary, root, run_path)
        if done is not None:  # no Ray to start: the ledger has the result
            reporter.note(f"run {rid} (resumed): finished already, nothing to evaluate; "
                          "its ledger holds the result")
            return done
    prepared = Prepared(run, rid, root, run_path, resumed, space, settings, robot_digest,
                        workers_of(exp, options.workers), campaign)
    if not resumed:
        old = predecessor(root, exp, rid)
        if old is not None and options.extend:
            check_robot(old, exp.robot.ref, robot_digest)
            budget = budget_of(old)
            assert budget is not None  # predecessor() found it
            rebuilt = continue_run(root, old.run_id, budget, rid, settings, prepared.problem,
                                   prepared.meta())
            if rebuilt is not None:
                reporter.note(f"note: {rebuilt}: the strategy was rebuilt from the ledger")
            reporter.note(f"run {rid} continues run {old.run_id}: its {old.evaluations} "
                          f"evaluations (budget {budget}) and its strategy, up to "
                          f"{exp.budget.max_evaluations} evaluations")
            return replace(prepared, resumed=True)
        if old is not None:
            reporter.note(f"note: run {old.run_id} is this experiment with a budget of "
                          f"{budget_of(old)} evaluations; `legbots submit {exp.source} "
                          f"--continue{store_flag(root)}` would go on from it instead")
        elif options.extend:
            raise LegbotsError(f"--continue: no run of experiment {exp.name!r} with a smaller "
                               f"budget.max_evaluations (and otherwise the same) in "
                               f"{root.url}; `legbots runs` lists the runs")
    return prepared
