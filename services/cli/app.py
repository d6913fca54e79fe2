"""The ``legbots`` command: one typer app per command group, each imported when used.

The root knows every command by name, module and one line of help
(:data:`COMMANDS`), so ``legbots --help`` and ``legbots --version`` import typer,
rich and nothing else of legbots' dependencies (no store, simulation, Ray or zenoh:
well under 0.3 s; ``python -m tests.benchmarks cli`` measures it). Running a command
imports its own module only, which imports what that command uses.
``tests/services/test_cli_app.py`` holds the help lines to the commands' own.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Annotated, Any

import typer
from typer.core import TyperCommand

from legbots_core import __version__
from services.cli.errors import OneLineErrors


@dataclass(frozen=True)
class Lazy:
    """A command the root loads when it runs.

    Attributes:
        module: the module that defines it.
        attr: the typer app (a command group) or the function (a command) in it.
        help: the first paragraph of its help, for the root's listing.
    """

    module: str
    attr: str
    help: str


COMMANDS: dict[str, Lazy] = {
    "evaluate": Lazy("services.cli.evaluate_cmd", "evaluate",
                     "Simulate one robot with one gait and print the score terms and a verdict."),
    "validate": Lazy("services.cli.validate_cmd", "validate",
                     "Check experiment or campaign files without running them."),
    "submit": Lazy("services.cli.submit_cmd", "submit",
                   "Run an experiment; submitting the same experiment again resumes it."),
    "runs": Lazy("services.cli.runs_cmd", "runs",
                 "Every run in the store with its status and its best in physical units."),
    "status": Lazy("services.cli.runs_cmd", "status",
                   "A run's progress: generations, the best so far in physical units, "
                   "failures."),
    "best": Lazy("services.cli.runs_cmd", "best", "The best evaluation of a run: parameters, "
                 "score terms, commands to replay and export; the Pareto front of a "
                 "multi-objective run."),
    "view": Lazy("services.cli.live_cmd", "view",
                 "Open the web 3D viewer of live evaluations (http://127.0.0.1:PORT)."),
    "watch": Lazy("services.cli.live_cmd", "watch",
                  "Print the progress and the live evaluations of runs as they stream."),
    "replay": Lazy("services.cli.live_cmd", "replay",
                   "Re-simulate an evaluation from the run's ledger and publish it for viewers."),
    "analyze": Lazy("services.cli.analyze_cmd", "analyze",
                    "Write an HTML report (figures embedded) and the CSV data behind every "
                    "figure."),
    "components": Lazy("services.cli.components_cmd", "app",
                       "Browse and export the parametric component library."),
    "store": Lazy("services.cli.store_cmd", "app",
                  "Inspect and maintain the content-addressed artifact store."),
    "corpus": Lazy("services.cli.corpus_cmd", "app",
                   "Browse and export the 22-robot corpus (or any robot file)."),
}
"""Every command, in the order the root's help lists them."""


def load(name: str) -> Any:
    """The click command ``name`` (typer's click), its module imported now."""
    spec = COMMANDS[name]
    obj = getattr(importlib.import_module(spec.module), spec.attr)
    if isinstance(obj, typer.Typer):
        cmd: Any = typer.main.get_group(obj)
    else:
        single = typer.Typer()
        single.command(name)(obj)
        cmd = typer.main.get_command(single)
    cmd.name = name
    return cmd


class LazyCommands(OneLineErrors):
    """The root group: commands from :data:`COMMANDS`, loaded on first use; its help
    lists them from their help lines without loading any."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._loaded: dict[str, Any] = {}
        self._listing = False

    # ctx and formatter are typer's click types (typer vendors click): Any, not to name them.
    def list_commands(self, ctx: Any) -> list[str]:
        """Every command name (see :data:`COMMANDS`)."""
        return [*COMMANDS, *(n for n in super().list_commands(ctx) if n not in COMMANDS)]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        """The command (loaded now), or, while the help is written, its listing entry."""
        if cmd_name not in COMMANDS:
            return super().get_command(ctx, cmd_name)
        if self._listing:
            return TyperCommand(cmd_name, help=COMMANDS[cmd_name].help)
        if cmd_name not in self._loaded:
            self._loaded[cmd_name] = load(cmd_name)
        return self._loaded[cmd_name]

    def format_help(self, ctx: Any, formatter: Any) -> None:
        """The root's help, listing the commands without importing them."""
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False


app = typer.Typer(
    name="legbots",
    help="Co-optimize the body and the gait of parametric legged robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    cls=LazyCommands,
)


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
