"""Shared CLI plumbing: user errors become one line on stderr and exit status 2.

Every error a user can cause is a :class:`LegbotsError` raised by a strict reader;
:func:`user_errors` prints it as exactly one line (``error: ...``, never wrapped,
embedded newlines joined) and exits with status 2. :class:`OneLineErrors` does the
same for click's own usage errors (a bad option value, a missing argument).
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup

from legbots_core.errors import LegbotsError
from store import artifacts
from store.roots import ENV_ROOT, FsspecRoot, LocalRoot, default_root, open_root

P = ParamSpec("P")
R = TypeVar("R")

console = Console()
err_console = Console(stderr=True, soft_wrap=True)
"""Errors: never wrapped, whatever the width (one error, one line)."""

USER_ERROR = 2


StoreOpt = Annotated[str | None, typer.Option(
    "--store", help=f"Store root: a path or an fsspec URL (default: ${ENV_ROOT}, else "
                    f"{default_root()}).", show_default=False)]
"""The ``--store`` option of every command that uses the store."""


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
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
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


def _spec(store: str | None) -> str | None:
    if store is not None and not store.strip():
        raise LegbotsError("--store '': expected a directory or an fsspec URL")
    return store


def open_store(store: str | None) -> artifacts.Store:
    """The store that ``--store`` names, for writing (a local root is created when used).

    Raises:
        LegbotsError: an empty ``--store``; CacheError: an unusable URL.
    """
    return artifacts.open_store(_spec(store))


def existing_root(store: str | None) -> LocalRoot | FsspecRoot:
    """The root that ``--store`` names, for reading: it must exist.

    Raises:
        LegbotsError: an empty ``--store``, or a local root that is not a directory
            (a typo in ``--store`` must not read as an empty store).
    """
    root = open_root(_spec(store))
    if root.local is not None and not root.local.is_dir():
        raise LegbotsError(f"no store at {root.local} (not a directory; check --store or "
                           f"${ENV_ROOT})")
    return root


def existing_store(store: str | None) -> artifacts.Store:
    """The store that ``--store`` names, for reading (see :func:`existing_root`)."""
    return artifacts.Store(existing_root(store))


def output_path(path: Path, option: str) -> Path:
    """Check, before any work, that ``path`` can be written (its directory is created).

    Raises:
        LegbotsError: the directory cannot be created or written, or ``path`` is a file.
    """
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise LegbotsError(f"{option} {path}: cannot create {parent} "
                           f"({e.strerror or e})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise LegbotsError(f"{option} {path}: {parent} is not writable")
    if path.exists() and not path.is_dir():
        raise LegbotsError(f"{option} {path}: a file is in the way (expected a directory)")
    return path


def parse_assignments(items: list[str] | None, option: str = "--set") -> dict[str, float]:
    """Parse ``K=V`` pairs into a name -> finite number map.

    Raises:
        LegbotsError: a pair without ``=`` or with a value that is not a finite number.
    """
    out: dict[str, float] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise LegbotsError(f"{option} {item!r}: expected NAME=VALUE")
        try:
            number = float(value)
        except ValueError:
            raise LegbotsError(f"{option} {item!r}: {value!r} is not a number") from None
        if number != number or number in (float("inf"), float("-inf")):
            raise LegbotsError(f"{option} {item!r}: expected a finite number")
        out[key] = number
    return out
