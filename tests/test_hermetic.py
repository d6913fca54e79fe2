"""No test touches the user's store: the suite's store is temporary, and a test that
writes under the default root fails; and Ctrl-C reaches the processes tests start
however the suite was started (tests/conftest.py)."""

from __future__ import annotations

import os
import subprocess
import sys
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


CTRL_C = '''
import subprocess, sys

def test_a_child_stops_at_ctrl_c():
    child = subprocess.run([sys.executable, "-c",
                            "import os, signal, time; os.kill(os.getpid(), signal.SIGINT); "
                            "time.sleep(30)"], timeout=60)
    assert child.returncode == -2  # Python's KeyboardInterrupt, re-raised as the signal
'''


def test_a_suite_started_with_ctrl_c_ignored_still_gives_its_processes_ctrl_c(
        tmp_path: Path) -> None:
    """``make test &``: the shell ignores SIGINT in the job; the suite's children get it."""
    (tmp_path / "conftest.py").write_text("from tests.conftest import hermetic_store\n")
    (tmp_path / "test_inner.py").write_text(CTRL_C)
    root = Path(__file__).resolve().parents[1]
    run = subprocess.run(["sh", "-c", 'trap "" INT; exec "$0" -m pytest -q -p no:cacheprovider '
                          '--rootdir "$1" "$1"', sys.executable, str(tmp_path)],
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(root)}, cwd=root)
    assert run.returncode == 0 and "1 passed" in run.stdout, run.stdout + run.stderr
