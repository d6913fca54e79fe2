"""Shared CLI plumbing: user errors become a message and exit status 2."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Annotated, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from legbots_core.errors import LegbotsError
from store.roots import ENV_ROOT, default_root

P = ParamSpec("P")
R = TypeVar("R")

console = Console()
err_console = Console(stderr=True)

USER_ERROR = 2


StoreOpt = Annotated[str | None, typer.Option(
    "--store", help=f"Store root: a path or an fsspec URL (default: ${ENV_ROOT}, else "
                    f"{default_root()}).", show_default=False)]
"""The ``--store`` option of every command that uses the store."""


def fail(message: str) -> typer.Exit:
    """Print ``message`` as an error and return the exit to raise (status 2)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, markup=True)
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


def parse_assignments(items: list[str] | None, option: str = "--set") -> dict[str, float]:
    """Parse ``K=V`` pairs into a name -> number map.

    Raises:
        LegbotsError: a pair without ``=`` or with a value that is not a number.
    """
    out: dict[str, float] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise LegbotsError(f"{option} {item!r}: expected NAME=VALUE")
        try:
            out[key] = float(value)
        except ValueError:
            raise LegbotsError(f"{option} {item!r}: {value!r} is not a number") from None
    return out
