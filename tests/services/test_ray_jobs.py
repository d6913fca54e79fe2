"""`legbots submit --address` against a cluster started with `ray start --head` (Ray Jobs)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.support import TINY, free_port

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_a_submission_runs_as_a_ray_job_on_a_started_cluster(tmp_path: Path) -> None:
    ray_dir = Path(tempfile.mkdtemp(prefix="lbray-", dir="/tmp"))  # short: AF_UNIX paths ≤ 107
    ray = shutil.which("ray", path=str(BIN))
    if ray is None:
        pytest.skip("the ray CLI is not installed next to this interpreter")
    # `ray start` is Ray's own CLI, not a legbots process: nothing of legbots fixes its
    # environment, so the test keeps the cluster on loopback itself. The legbots
    # processes (the CLI here, the job's entrypoint) fix theirs on their own
    # (services/__init__.py); tests/services/test_runtime.py checks that without help.
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("RAY_")},
           "RAY_TMPDIR": str(ray_dir), "PATH": f"{BIN}:{os.environ.get('PATH', '')}"}
    ray_env = {**env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
    gcs, dash, agent, agent_grpc, metrics, client, renv = (free_port() for _ in range(7))
    # Free ports for everything a second cluster on this machine would otherwise share with
    # the session's (the job agent's default 52365 among them).
    started = subprocess.run(
        [ray, "start", "--head", f"--port={gcs}", "--num-cpus=2", "--include-dashboard=true",
         "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}",
         f"--dashboard-agent-listen-port={agent}", f"--dashboard-agent-grpc-port={agent_grpc}",
         f"--metrics-export-port={metrics}", f"--ray-client-server-port={client}",
         f"--runtime-env-agent-port={renv}",
         "--disable-usage-stats", f"--temp-dir={ray_dir}"],
        env=ray_env, capture_output=True, text=True, timeout=120)
    assert started.returncode == 0, started.stderr
    try:
        exp = tmp_path / "job" / "tiny.toml"
        exp.parent.mkdir()
        exp.write_text(TINY)
        store = tmp_path / "store"
        address = f"http://127.0.0.1:{dash}"
        out = subprocess.run([str(BIN / "legbots"), "submit", str(exp), "--address", address,
                              "--store", str(store)], env=env, capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "submitted 1 run(s) as Ray job tiny-" in out.stdout
        deadline = time.monotonic() + 240
        runs = ""
        while time.monotonic() < deadline:
            runs = subprocess.run([str(BIN / "legbots"), "runs", "--store", str(store)], env=env,
                                  capture_output=True, text=True, timeout=60).stdout
            if "finished" in runs:
                break
            time.sleep(2)
        assert "finished" in runs, runs
        assert " 15 " in runs, "the job ran the whole experiment"
    finally:
        # Not `ray stop`: it would stop every cluster of the machine, the session's too.
        # Every process of this cluster carries its temp dir in its command line.
        subprocess.run(["pkill", "-9", "-f", str(ray_dir)], capture_output=True, timeout=60)
        shutil.rmtree(ray_dir, ignore_errors=True)
