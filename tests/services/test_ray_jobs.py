"""`legbots submit --address` against a cluster started with `ray start --head` (Ray Jobs)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.support import TINY, free_port

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Head:
    """A head node started with `ray start`: its dashboard and the environment of the
    legbots processes the tests start against it."""

    address: str
    env: dict[str, str]

    def legbots(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(BIN / "legbots"), *args], env=self.env,
                              capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def head() -> Iterator[Head]:
    ray_dir = Path(tempfile.mkdtemp(prefix="lbray-", dir="/tmp"))  # short: AF_UNIX paths ≤ 107
    ray = shutil.which("ray", path=str(BIN))
    if ray is None:
        pytest.skip("the ray CLI is not installed next to this interpreter")
    # `ray start` is Ray's own CLI, not a legbots process: nothing of legbots fixes its
    # environment, so the test keeps the cluster on loopback itself. The legbots
    # processes (the CLI here, the job's entrypoint) fix theirs on their own
    # (services/__init__.py); tests/services/test_runtime.py checks that without help.
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("RAY_")},
           "RAY_TMPDIR": str(ray_dir), "PATH": f"{BIN}:{os.environ.get('PATH', '')}",
           "PYTHONPATH": str(REPO)}  # this checkout's legbots, in the job's driver too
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
        yield Head(f"http://127.0.0.1:{dash}", env)
    finally:
        # Not `ray stop`: it would stop every cluster of the machine, the session's too.
        # Every process of this cluster carries its temp dir in its command line.
        subprocess.run(["pkill", "-9", "-f", str(ray_dir)], capture_output=True, timeout=60)
        shutil.rmtree(ray_dir, ignore_errors=True)


@pytest.mark.slow
def test_a_submission_runs_as_a_ray_job_on_a_started_cluster(head: Head,
                                                             tmp_path: Path) -> None:
    exp = tmp_path / "job" / "tiny.toml"
    exp.parent.mkdir()
    exp.write_text(TINY)
    store = tmp_path / "store"
    out = head.legbots("submit", str(exp), "--address", head.address, "--store", str(store))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "submitted 1 run(s) as Ray job tiny-" in out.stdout
    assert "15 evaluations, best score" in out.stdout, "the client followed the job's log"
    runs = head.legbots("runs", "--store", str(store)).stdout
    assert "finished" in runs, runs
    assert " 15 " in runs, "the job ran the whole experiment"


def _runs(head: Head, store: Path) -> list[dict[str, Any]]:
    got = head.legbots("runs", "--store", str(store), "--json", timeout=120)
    return list(json.loads(got.stdout)) if got.returncode == 0 else []


@pytest.mark.slow
def test_a_campaign_job_outlives_its_client_and_a_resubmission_resumes_it(
        head: Head, tmp_path: Path) -> None:
    """Ctrl-C in the client once the campaign evaluates: the client says the job goes on
    and how to stop it; the job completes both runs; the same file submitted again gets
    a new job (the first one's id has ended) that resumes the finished ledgers."""
    from store import ledger as ledgers

    camp, store, client = _campaign_job(head, tmp_path, "camp")
    client.send_signal(signal.SIGINT)
    out, err = client.communicate(timeout=60)
    assert client.returncode == 130, out + err
    sid = re.search(r"submitted 2 run\(s\) as Ray job (\S+)", out)
    assert sid is not None and sid[1].startswith("camp-"), out
    assert f"Ray job {sid[1]} goes on running" in err and f"ray job stop {sid[1]}" in err, err

    listed: list[dict[str, Any]] = []
    until = time.monotonic() + 300
    while time.monotonic() < until:  # the job, its client gone, ends the campaign
        listed = _runs(head, store)
        if len(listed) == 2 and all(r["status"] == "finished" for r in listed):
            break
        time.sleep(2)
    assert [r["status"] for r in listed] == ["finished", "finished"], listed
    progress = listed[0]["campaign"]
    assert progress == listed[1]["campaign"] and progress["id"] == sid[1]
    assert (progress["runs"], progress["runs_finished"], progress["evaluations"],
            progress["budget"]) == (2, 2, 80, 80), progress
    for r in listed:  # every evaluation once, in a ledger whose chain holds
        evals = [e["candidate_id"] for e in ledgers.verify(store, r["run_id"]).records
                 if e["type"] == "evaluation"]
        assert len(evals) == len(set(evals)) == 40, r["run_id"]

    again = head.legbots("submit", str(camp), "--address", head.address, "--store", str(store))
    assert again.returncode == 0, again.stdout + again.stderr
    new = re.search(r"as Ray job (\S+) \(job (\S+) had ended, SUCCEEDED", again.stdout)
    assert new is not None and new[2] == sid[1] and new[1].startswith(sid[1] + "-"), \
        again.stdout
    assert again.stdout.count("finished already, nothing to evaluate") == 2, again.stdout


@pytest.mark.slow
def test_a_stopped_campaign_job_stops_its_runs_resumably_and_a_resubmission_ends_them(
        head: Head, tmp_path: Path) -> None:
    """`ray job stop` while the client follows: the job's driver gets the Ctrl-C of a
    local submit (every run stops at a resumable point), the client says how to resume;
    the same file submitted again (--detach) resumes both runs to their budgets, each
    candidate evaluated once."""
    from store import ledger as ledgers

    camp, store, client = _campaign_job(head, tmp_path, "stopped")
    ray_env = {**head.env, "RAY_ADDRESS": head.address}
    ids = subprocess.run([str(BIN / "ray"), "job", "list"], env=ray_env, capture_output=True,
                         text=True, timeout=120).stdout
    sid = re.search(r"submission_id='(stopped-[0-9a-f]+)'", ids)
    assert sid is not None, ids
    stop = subprocess.run([str(BIN / "ray"), "job", "stop", sid[1]], env=ray_env,
                          capture_output=True, text=True, timeout=180)
    assert stop.returncode == 0, stop.stdout + stop.stderr
    out, err = client.communicate(timeout=120)
    assert client.returncode == 130, out + err
    assert f"Ray job {sid[1]} stopped: submit the same file again to resume" in err, err
    assert out.count("workers (shared by 2 runs)") == 2, out  # one pool for the campaign
    assert out.count("stopped at a resumable point") == 2, out  # the job's log, followed
    rids = ledgers.runs(store)
    cut = sum(1 for rid in rids for r in ledgers.verify(store, rid).records
              if r["type"] == "evaluation")
    assert len(rids) == 2 and cut < 80, (rids, cut)

    again = head.legbots("submit", str(camp), "--address", head.address, "--store",
                         str(store), "--detach")
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"(job {sid[1]} had ended, STOPPED" in again.stdout, again.stdout
    listed: list[dict[str, Any]] = []
    until = time.monotonic() + 300
    while time.monotonic() < until:
        listed = _runs(head, store)
        if len(listed) == 2 and all(r["status"] == "finished" for r in listed):
            break
        time.sleep(2)
    assert [r["status"] for r in listed] == ["finished", "finished"], listed
    for rid in rids:
        evals = [e["candidate_id"] for e in ledgers.verify(store, rid).records
                 if e["type"] == "evaluation"]
        assert len(evals) == len(set(evals)) == 40, rid


def _campaign_job(head: Any, tmp_path: Path, name: str
                  ) -> tuple[Path, Path, subprocess.Popen[str]]:
    """Submit the tiny two-run campaign (40 evaluations each) named ``name`` to ``head`` as
    a job and return once a run has logged an evaluation: (file, store, client)."""
    from tests.services.test_cli_submit import TINY_CAMPAIGN

    camp = tmp_path / "job" / "camp.toml"
    camp.parent.mkdir()
    camp.write_text(TINY_CAMPAIGN.replace("max_evaluations = 15", "max_evaluations = 40")
                    .replace('name = "camp"', f'name = "{name}"'))
    store = tmp_path / "store"
    args = [str(BIN / "legbots"), "submit", str(camp), "--address", head.address,
            "--store", str(store)]
    client = subprocess.Popen(args, env=head.env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not any('"type":"evaluation"' in f.read_text()
                  for f in store.glob("runs/*/ledger.jsonl")):
        assert client.poll() is None and time.monotonic() < deadline, client.communicate()
        time.sleep(0.5)
    return camp, store, client
