"""Shared fixtures for the whole suite.

``services`` is imported first, before any test module can import ray or numpy: it
fixes the environment Ray reads once at import (loopback only) and the one BLAS
thread, exactly as the CLI does (see services/__init__.py). pyproject.toml's
``-p services`` loads it even earlier, before the plugins (zarr's imports numpy);
the import here keeps it first when pytest runs without that option.

Hermetic store: no test reads or writes the user's store. For the whole session
``LEGBOTS_STORE`` names a temporary store (so ``WorkerContext()``, ``open_store()``
and the Ray workers, which inherit the environment, all use it; compiled robots are
shared between tests, as a user's store would share them), and ``XDG_CACHE_HOME``
points the last fallback (``store.roots.default_root``) into the session's
temporary directory too. After every test, that fallback must still not exist: a
test that reaches it (by clearing ``LEGBOTS_STORE`` and opening the default root)
fails, naming itself (tests/test_hermetic.py shows it).

Ctrl-C reaches the processes the tests start however the suite was started: a shell
starts a background job (``make test &``, ``nohup``) with SIGINT ignored, every child
inherits that, and the tests that stop a real ``legbots`` process with Ctrl-C would
see it ignored. A handled signal is reset to the default at ``exec``, so restoring
Python's own handler here gives every child the default again.
"""

from __future__ import annotations

import os
import shutil
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

import services  # noqa: F401  (for its environment, before ray is imported)
from store.roots import ENV_ROOT, default_root
from tests.support import TINY

_HERMETIC = ("LEGBOTS_STORE", "LEGBOTS_STORE_OPTIONS", "XDG_CACHE_HOME")

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session", autouse=True)
def hermetic_store(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The session's store (``LEGBOTS_STORE``), with the default root moved into tmp."""
    base = tmp_path_factory.mktemp("hermetic")
    saved = {k: os.environ.get(k) for k in _HERMETIC}
    os.environ.pop("LEGBOTS_STORE_OPTIONS", None)  # a user's S3 credentials: not ours
    os.environ["XDG_CACHE_HOME"] = str(base / "xdg-cache")
    os.environ[ENV_ROOT] = str(base / "store")
    try:
        yield base / "store"
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(autouse=True)
def no_default_store(hermetic_store: Path) -> Iterator[None]:
    """Fail the test that wrote under the default root (the user's store outside tests)."""
    yield
    fallback = default_root()
    if fallback.exists():
        shutil.rmtree(fallback, ignore_errors=True)  # so the next test is judged on its own
        pytest.fail(f"this test wrote under the default store root {fallback} "
                    f"(outside tests: the user's store); pass a store or use LEGBOTS_STORE")


SERIAL_GROUP = "services"
"""The xdist group whose tests run one after another on one worker (``make test`` runs two).

``tests/services`` (Ray, zenoh, the CLI's runs, the browser) but its Ray-free files
(:data:`PARALLEL_PATHS`), and every ``ray`` or ``slow`` test anywhere: their faults and
timeouts are real and timed, and two of them side by side would share the 2 cores with
each other's Ray clusters. The rest (geometry, components, the store, the strategies, the
CLI's parsing and validation) runs on the other worker beside them.
"""
SERIAL_PATHS = ("tests/services/", "tests/test_hermetic.py", "tests/deploy/",
                "tests/store/test_concurrency.py", "tests/components/test_cpu.py")
"""Besides ``ray`` and ``slow``: the tests that start many processes or time a signal."""
PARALLEL_PATHS = tuple(f"tests/services/{name}.py" for name in (
    "test_cli_corpus", "test_cli_evaluate", "test_cli_fuzz", "test_cli_validate",
    "test_coordinator", "test_quantities", "test_warmup"))
"""The files of ``tests/services`` that start neither Ray nor zenoh and time nothing (the
CLI's parsing and validation, the coordinator on an in-process pool, the warm-up's
compiles): about 37 s of the serial group's 480 that run beside it instead. Their ``ray``
or ``slow`` tests, if any, stay in the group."""


@pytest.hookimpl(tryfirst=True)  # before -m deselects
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark ``ray`` every test that starts (or shares) the local Ray: ``make test-fast``
    leaves them out with the ``slow`` ones. Put the tests of :data:`SERIAL_PATHS` (but
    :data:`PARALLEL_PATHS`), ``ray`` and ``slow`` in the xdist group :data:`SERIAL_GROUP`
    (``--dist loadgroup``)."""
    root = Path(str(config.rootpath))
    for item in items:
        if "ray_cluster" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.ray)
        rel = Path(str(item.path)).relative_to(root).as_posix()
        if ((rel.startswith(SERIAL_PATHS) and not rel.startswith(PARALLEL_PATHS))
                or item.get_closest_marker("ray") is not None
                or item.get_closest_marker("slow") is not None):
            item.add_marker(pytest.mark.xdist_group(SERIAL_GROUP))


@pytest.fixture
def tiny_experiment(tmp_path: Path) -> Path:
    """The tiny experiment (tests.support.TINY) written to ``tmp_path/tiny.toml``."""
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    return f
