"""No test touches the user's store: the suite's store is temporary, and a test that
writes under the default root fails (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.evaluation import WorkerContext
from store.roots import ENV_ROOT, default_root

pytest_plugins = ["pytester"]


def test_the_default_root_is_inside_the_sessions_temporary_directory(
        hermetic_store: Path) -> None:
    assert default_root().is_relative_to(hermetic_store.parent)
    assert not default_root().is_relative_to(Path.home())


def test_a_worker_context_without_a_store_uses_the_sessions_store(hermetic_store: Path) -> None:
    ctx = WorkerContext()
    assert ctx.cache.store.root.local == hermetic_store.resolve()


INNER = '''
import os
from store.roots import ENV_ROOT, default_root
from store.artifacts import open_store

def test_writes_to_the_default_root():
    del os.environ[ENV_ROOT]
    try:
        (default_root() / "objects").mkdir(parents=True)
    finally:
        os.environ[ENV_ROOT] = "elsewhere"

def test_keeps_to_its_store(tmp_path):
    open_store(str(tmp_path / "s"))
'''


def test_a_test_that_writes_under_the_default_root_fails(pytester: pytest.Pytester) -> None:
    pytester.makeconftest("from tests.conftest import hermetic_store, no_default_store\n")
    pytester.makepyfile(test_inner=INNER)
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*test_writes_to_the_default_root*",
                                 "*wrote under the default store root*"])
    assert ENV_ROOT in __import__("os").environ
