"""The ``legbots`` command: one typer app per command group."""

from __future__ import annotations

from typing import Annotated

import typer

from legbots_core import __version__
from services.cli import components_cmd

app = typer.Typer(
    name="legbots",
    help="Co-optimize the body and the gait of parametric legged robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(components_cmd.app, name="components")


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
