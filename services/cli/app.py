"""The ``legbots`` command: one typer app per command group."""

from __future__ import annotations

from typing import Annotated

import typer

from legbots_core import __version__
from services.cli import (
    analyze_cmd,
    components_cmd,
    corpus_cmd,
    evaluate_cmd,
    live_cmd,
    runs_cmd,
    store_cmd,
    submit_cmd,
    validate_cmd,
)
from services.cli.common import OneLineErrors

app = typer.Typer(
    name="legbots",
    help="Co-optimize the body and the gait of parametric legged robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    cls=OneLineErrors,
)
app.add_typer(components_cmd.app, name="components")
app.add_typer(store_cmd.app, name="store")
app.add_typer(corpus_cmd.app, name="corpus")
app.command("evaluate")(evaluate_cmd.evaluate)
app.command("validate")(validate_cmd.validate)
app.command("submit")(submit_cmd.submit)
app.command("runs")(runs_cmd.runs)
app.command("status")(runs_cmd.status)
app.command("best")(runs_cmd.best)
app.command("view")(live_cmd.view)
app.command("watch")(live_cmd.watch)
app.command("replay")(live_cmd.replay)
app.command("analyze")(analyze_cmd.analyze)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"legbots {__version__}")
        raise typer.Exit()


@app.callback()
def root(version: Annotated[bool, typer.Option(
        "--version", callback=_version, is_eager=True, help="Print the version and exit.")] = False,
         ) -> None:
    """legbots: parametric legged robots, simulated in PyBullet, optimized with CMA-ES."""


def main() -> None:
    """Console-script entry point."""
    app()
