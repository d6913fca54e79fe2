"""Shared CLI plumbing: the store options and openers, input helpers, and (from
:mod:`services.cli.errors`) user errors as one line on stderr and exit status 2."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from legbots_core.errors import LegbotsError
from services.cli.errors import (  # re-exported for the command modules (__all__)
    USER_ERROR,
    OneLineErrors,
    console,
    err_console,
    fail,
    print_error,
    user_errors,
)
from store import artifacts
from store.roots import ENV_ROOT, FsspecRoot, LocalRoot, default_root, open_root

__all__ = ["USER_ERROR", "OneLineErrors", "StoreOpt", "console", "err_console",
           "existing_root", "existing_store", "fail", "open_store", "output_path",
           "parse_assignments", "print_error", "user_errors"]

StoreOpt = Annotated[str | None, typer.Option(
    "--store", help=f"Store root: a path or an fsspec URL (default: ${ENV_ROOT}, else "
                    f"{default_root()}).", show_default=False)]
"""The ``--store`` option of every command that uses the store."""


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
