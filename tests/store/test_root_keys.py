"""A local root never follows a key out of its directory (crafted manifests, ledgers)."""

from __future__ import annotations

from pathlib import Path

import pytest

from legbots_core.cache import CacheError
from store.roots import LocalRoot


@pytest.mark.parametrize("key", ["../outside", "objects/../../etc/passwd", "/etc/passwd",
                                 "objects//x", "./x", "a/./b", "a/.."])
def test_keys_that_would_leave_the_root_are_refused(tmp_path: Path, key: str) -> None:
    (tmp_path / "root").mkdir()
    (tmp_path / "outside").write_bytes(b"secret")
    root = LocalRoot(tmp_path / "root")
    with pytest.raises(CacheError, match="plain relative path"):
        root.read_many([key])


def test_plain_keys_are_served(tmp_path: Path) -> None:
    root = LocalRoot(tmp_path)
    root.write("objects/ab/file.bin", b"data")
    assert root.read_many(["objects/ab/file.bin"]) == {"objects/ab/file.bin": b"data"}
