"""The CLI's error plumbing, light enough for the root command to import.

Every error a user can cause is a :class:`LegbotsError` raised by a strict reader;
:func:`user_errors` prints it as exactly one line (``error: ...``, never wrapped,
embedded newlines joined) and exits with status 2. :class:`OneLineErrors` does the
same for click's own usage errors (a bad option value, a missing argument).

Only typer and rich are imported here (``legbots --help`` and ``--version`` load this
and nothing of the store, the simulation or Ray: see services/cli/app.py).
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup

from legbots_core.errors import LegbotsError

P = ParamSpec("P")
R = TypeVar("R")

console = Console()
err_console = Console(stderr=True, soft_wrap=True)
"""Errors: never wrapped, whatever the width (one error, one line)."""

USER_ERROR = 2


def print_error(message: str) -> None:
    """Print ``error: MESSAGE`` on stderr as one line (newlines in the message joined)."""
    one_line = " ".join(message.split())
    err_console.print(f"[bold red]error:[/] {escape(one_line)}", highlight=False, markup=True,
                      soft_wrap=True)


def fail(message: str) -> typer.Exit:
    """Print ``message`` as an error and return the exit to raise (status 2)."""
    print_error(message)
    return typer.Exit(USER_ERROR)


def user_errors(fn: Callable[P, R]) -> Callable[P, R]:
    """Turn :class:`LegbotsError` (bad input) into a clear message and exit status 2."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except LegbotsError as e:
            raise fail(str(e)) from None

    return wrapper


class OneLineErrors(TyperGroup):
    """The root command group: a usage error (bad option value, missing argument, unknown
    command) is one ``error:`` line and its status (2), not click's usage block."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        """Run the command; in standalone mode a usage error is one line on stderr."""
        kwargs["standalone_mode"] = False
        if not standalone_mode:
            return super().main(*args, **kwargs)
        try:
            rv = super().main(*args, **kwargs)
        except typer.Abort:
            print_error("aborted")
            sys.exit(1)
        except typer.TyperException as e:  # typer's click exceptions derive from it
            if type(e).__name__ == "NoArgsIsHelpError":  # `legbots store`: show the help
                e.show()  # type: ignore[attr-defined]
            else:
                ctx = getattr(e, "ctx", None)
                hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
                print_error(getattr(e, "format_message", e.__str__)() + hint)
            sys.exit(getattr(e, "exit_code", USER_ERROR))
        sys.exit(rv if isinstance(rv, int) else 0)  # rv: the exit status of a typer.Exit
