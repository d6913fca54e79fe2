"""``legbots analyze``: a self-contained HTML report of runs or of a campaign."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from legbots_core.errors import LegbotsError
from services.cli.common import StoreOpt, console, existing_root, user_errors


@user_errors
def analyze(
    names: Annotated[list[str], typer.Argument(
        help="Run ids, a campaign name (its runs <name>-...) or a campaign file.")],
    out: Annotated[Path | None, typer.Option(
        "--out", help="Directory of the report (default: ./<first name>-analysis).")] = None,
    no_simulate: Annotated[bool, typer.Option(
        "--no-simulate", help="Do not re-simulate the best evaluations (no gait diagram, "
        "joints, path or foot loci).")] = False,
    recording: Annotated[list[Path] | None, typer.Option(
        "--recording", help="A recording of a run's best (legbots replay RUN --record "
        "FILE.zarr) to draw instead of re-simulating it.")] = None,
    store: StoreOpt = None,
) -> None:
    """Write an HTML report (figures embedded) and the CSV data behind every figure."""
    from services.analysis.report import analyze as write_report  # matplotlib: only here

    for r in recording or []:
        if not r.exists():
            raise LegbotsError(f"--recording {r}: no such recording")
    root = existing_root(store)
    target = out or Path(f"{Path(names[0]).stem}-analysis")
    if target.exists() and not target.is_dir():
        raise LegbotsError(f"--out {target}: exists and is not a directory")
    page = write_report(root, store, names, target, not no_simulate, tuple(recording or ()),
                        lambda line: console.print(line, markup=False, highlight=False))
    console.print(f"report: {page}", highlight=False, soft_wrap=True)
    console.print(f"data:   {page.parent / 'data'}", highlight=False, soft_wrap=True)
