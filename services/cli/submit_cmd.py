"""``legbots submit``: run an experiment locally (embedded Ray) or on a cluster (Ray Jobs).

The command parses its options, calls :mod:`services.campaign` and prints; the
orchestration prints nothing itself and reports through the :class:`TerminalReporter`
here.
"""

from __future__ import annotations

import shlex
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Group
from rich.live import Live

from legbots_core.experiment.campaign import Run, load_runs
from legbots_core.experiment.model import run_id
from services import actors
from services.campaign import execute, prepare
from services.campaign.checks import check_run
from services.campaign.prepare import Options, Outcome, StartupInterrupted
from services.cli.common import StoreOpt, console, err_console, user_errors
from services.progress import Display, PlainProgress
from services.quantities import physical


class TerminalReporter:
    """Notes as lines on stdout; progress as a live display on a terminal, one plain line
    per generation on a log or a pipe, nothing with ``--quiet``."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def note(self, text: str) -> None:
        """Print one line as it is (no markup; a command in it is never wrapped)."""
        console.print(text, markup=False, highlight=False, soft_wrap=True)

    @contextmanager
    def watch(self, runs: list[tuple[str, int | None]]) -> Iterator[prepare.WatchFn]:
        """The runs' live display (a terminal) or plain progress lines (a log, a pipe)."""
        if self.quiet:
            yield lambda rid, p: None
        elif console.is_terminal:
            displays = {rid: Display(rid, total) for rid, total in runs}
            with Live(Group(*displays.values()), console=console, refresh_per_second=4,
                      transient=False):
                yield lambda rid, p: displays[rid].update(p)
        else:
            plain = {rid: PlainProgress(rid, total, self.note) for rid, total in runs}
            yield lambda rid, p: plain[rid].update(p)


def print_outcome(s: Outcome) -> None:
    """The run's result and the command to see its best."""
    best = s.best_terms
    console.print(f"\n[bold]{s.run_id}[/]: {s.evaluations} evaluations, best score "
                  f"{s.best_score:.5g}", highlight=False)
    if "x_mm" in best:
        console.print(f"  best walk: {best['x_mm']:.0f} mm forward in "
                      f"{best['duration_s']:.0f} s ({best['speed_mm_s']:.0f} mm/s), energy "
                      f"{best['energy_nms']:.2f} N·m·s, contact impulse "
                      f"{best['impulse_ns']:.2f} N·s", highlight=False)
    elif "reached" in best:
        console.print(f"  best: {physical(best)}", highlight=False)
    console.print(f"  results: {s.run_dir}\n  next: legbots best {s.run_id}"
                  f"{s.store_flag}   "
                  f"(parameters, and the commands to replay or export it)",
                  highlight=False, soft_wrap=True)  # a command to copy: never wrapped


def submit_to_cluster(address: str, args: list[str], rid: str, file: Path, runs: list[Run],
                      store: str | None, detach: bool) -> None:
    """Submit ``args`` as the Ray Job ``rid`` (or follow the one running under that id),
    say how to follow and stop it, and follow its log until it ends (not ``detach``).

    Ctrl-C stops only this client, and says so: the job goes on on the cluster.
    Exits 1 when the job failed, 130 when it was stopped (or on Ctrl-C).
    """
    env = f"RAY_ADDRESS={address}"
    try:
        sub = actors.submit_job(address, shlex.join(args), rid,
                                working_dir=str(file.resolve().parent))
    except KeyboardInterrupt:
        err_console.print(f"interrupted while submitting Ray job {rid} (or one named after "
                          f"it): `{env} ray job list` tells whether it was submitted, "
                          f"`{env} ray job stop ID` stops it", highlight=False,
                          markup=False, soft_wrap=True)
        raise typer.Exit(130) from None
    sid = sub.submission_id
    if sub.running:
        console.print(f"Ray job {sid} runs these {len(runs)} run(s) already: following it "
                      "(submit again once it ends to resume its runs)", highlight=False)
    else:
        again = "" if sub.ended is None else \
            f" (job {rid} had ended, {sub.ended}: this one resumes its runs' ledgers)"
        console.print(f"submitted {len(runs)} run(s) as Ray job {sid}{again}",
                      highlight=False, soft_wrap=True)
    flag = f" --store {shlex.quote(store)}" if store else ""
    console.print(f"  follow: {env} ray job logs --follow {sid}\n"
                  f"  stop:   {env} ray job stop {sid}   (its runs stop; submit the same "
                  f"file again to resume them)\n"
                  f"  progress: legbots runs{flag}", highlight=False, markup=False,
                  soft_wrap=True)
    if detach:
        return
    try:
        status = actors.follow_job(address, sid, lambda line: console.print(
            line, highlight=False, markup=False, soft_wrap=True))
    except KeyboardInterrupt:
        err_console.print(f"Ctrl-C stops this client only: Ray job {sid} goes on running on "
                          f"the cluster; follow it with `{env} ray job logs --follow {sid}`, "
                          f"stop it with `{env} ray job stop {sid}`", highlight=False,
                          markup=False, soft_wrap=True)
        raise typer.Exit(130) from None
    if status == "SUCCEEDED":
        return
    err_console.print(f"Ray job {sid} {status.lower()}"
                      + (": submit the same file again to resume its runs"
                         if status == "STOPPED" else ": its log above says why"),
                      highlight=False, markup=False, soft_wrap=True)
    raise typer.Exit(130 if status == "STOPPED" else 1)


@user_errors
def submit(
    file: Annotated[Path, typer.Argument(help="Experiment or campaign file (TOML).")],
    address: Annotated[str | None, typer.Option(
        "--address", help="Ray dashboard of a cluster, http://HOST:8265 (submits a Ray Job).")
    ] = None,
    restart: Annotated[bool, typer.Option(
        "--restart", help="Start afresh instead of resuming.")] = False,
    extend: Annotated[bool, typer.Option(
        "--continue", help="Continue the run of this experiment with a smaller "
        "budget.max_evaluations (its ledger and strategy; that run stays as it is) instead "
        "of starting afresh; a run begun already is resumed.")] = False,
    repair_ledger: Annotated[bool, typer.Option(
        "--repair-ledger", help="Resume a run whose ledger does not verify from the records "
        "before the first bad one (the ledger is kept aside as ledger.jsonl.corrupt-N).")
    ] = False,
    workers: Annotated[int | None, typer.Option(
        "--workers", help="Evaluator actors (default: the experiment's).")] = None,
    store: StoreOpt = None,
    no_dashboard: Annotated[bool, typer.Option(
        "--no-dashboard", help="Do not start the Ray dashboard.")] = False,
    dashboard_port: Annotated[int, typer.Option(
        "--dashboard-port", min=0, max=65535,
        help="Port of the embedded Ray's dashboard on 127.0.0.1 (0: 8265 when free, else "
        "a free one; a port in use is an error).")] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", help="No live display.")] = False,
    detach: Annotated[bool, typer.Option(
        "--detach", help="With --address: return once the job is submitted instead of "
        "following its log until it ends.")] = False,
    stream: Annotated[str | None, typer.Option(
        "--stream", help="zenoh endpoint to listen on for viewers (default: $LEGBOTS_ZENOH, "
        "then the experiment's [streaming], tcp/127.0.0.1:7447).")] = None,
) -> None:
    """Run an experiment; submitting the same experiment again resumes it."""
    runs = load_runs(file)
    campaign = prepare.campaign_of(file, runs)
    if address is not None:
        robots: dict[str, Any] = {}  # one load of each robot file for the whole campaign
        for run in runs:
            check_run(run, robots)
        rid = run_id(runs[0].experiment) if campaign is None else str(campaign["id"])
        args = ["legbots", "submit", file.name]  # the job's log: one line per generation
        if restart:
            args.append("--restart")
        if repair_ledger:
            args.append("--repair-ledger")
        if extend:
            args.append("--continue")
        if store:
            args += ["--store", store]
        if workers is not None:
            args += ["--workers", str(workers)]
        submit_to_cluster(address, args, rid, file, runs, store, detach)
        return
    options = Options(store, restart, repair_ledger, workers, not no_dashboard,
                      dashboard_port or None, stream, extend)
    reporter = TerminalReporter(quiet)
    try:  # every run of the file at once, sharing one pool of workers
        outcomes = execute.submit_local(runs, options, reporter, campaign)
    except StartupInterrupted:
        ids = ", ".join(run_id(r.experiment) for r in runs)
        err_console.print(f"interrupted while starting Ray: run{'s' if len(runs) > 1 else ''} "
                          f"{ids} did not start, nothing was evaluated", highlight=False)
        raise typer.Exit(130) from None
    if any(s.interrupted for s in outcomes):
        raise typer.Exit(130)
    for s in outcomes:
        print_outcome(s)
