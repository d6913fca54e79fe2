"""Digests of source trees: what enters store addresses and evaluation records."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path


def tree_digest(base: Path, names: Sequence[str], suffixes: Sequence[str] = (".py",)) -> str:
    """sha256 over the files ``names`` (files or directories under ``base``, searched
    recursively) whose suffix is in ``suffixes``: each file's path relative to ``base``
    and its bytes, in sorted order."""
    h = hashlib.sha256()
    for name in names:
        p = base / name
        files = sorted(f for f in p.rglob("*") if f.suffix in suffixes) if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(base)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()
