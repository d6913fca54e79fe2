"""A run on a Ray cluster of three nodes on this machine: a head and two worker nodes.

The cluster is held by a child process (tests/services/multinode.py); the run is
``legbots submit`` attached to it through ``RAY_ADDRESS``, as the driver of a Ray Job
is (deploy/). The head has no CPUs, each worker node one, so the two evaluators can
only run one on each worker node. Killing a worker node mid-run kills the raylet, the
agents and the evaluator on it at once (a machine lost); Ray restarts the evaluator on
the node that replaces it while the other one goes on.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import pytest

from store import ledger as ledgers
from tests.services.test_service import facts
from tests.support import TINY

pytestmark = [pytest.mark.slow, pytest.mark.ray]

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]
EXPERIMENT = TINY.replace('name = "tiny"', 'name = "multinode"').replace(
    "duration_s = 0.3", "duration_s = 0.6").replace(
    "max_evaluations = 15", "max_evaluations = 20")
"""0.6 s episodes, 20 evaluations: a few seconds of work for two workers, enough for a kill
to land mid-run."""
EVALUATORS = ("-eval-0", "-eval-1")


class ClusterHost:
    """The child process holding the cluster; one JSON line per command."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.services.multinode", "--workers", "2"], cwd=REPO,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        hello = self._answer(timeout_s=120.0)
        self.address: str = hello["address"]
        self.head: str = hello["head"]
        self.workers: list[str] = hello["workers"]

    def _answer(self, timeout_s: float = 150.0) -> dict[str, Any]:
        out: IO[str] | None = self.proc.stdout
        assert out is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = out.readline()
            if not line:
                raise RuntimeError(f"the cluster host ended (status {self.proc.poll()})")
            if line.startswith("{"):  # Ray may log to stdout too
                answer: dict[str, Any] = json.loads(line)
                return answer
        raise TimeoutError("the cluster host did not answer")

    def ask(self, *words: str) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(" ".join(words) + "\n")
        self.proc.stdin.flush()
        return self._answer()

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def cluster() -> Iterator[ClusterHost]:
    host = ClusterHost()
    try:
        yield host
    finally:
        host.close()


def submit(cluster: ClusterHost, exp: Path, store: Path) -> subprocess.Popen[str]:
    """``legbots submit`` as the driver on the cluster (how a Ray Job's entrypoint runs)."""
    env = {**os.environ, "RAY_ADDRESS": cluster.address}
    return subprocess.Popen([str(BIN / "legbots"), "submit", str(exp), "--store", str(store),
                             "--quiet"], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def evaluations(store: Path, rid: str) -> int:
    if rid not in ledgers.runs(store):
        return 0
    return sum(r["type"] == "evaluation" for r in ledgers.read(store, rid).records)


def wait_for_evaluations(store: Path, rid: str, n: int, child: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 120
    while evaluations(store, rid) < n:
        assert child.poll() is None and time.monotonic() < deadline, "the run ended early"
        time.sleep(0.05)


def finish(child: subprocess.Popen[str]) -> str:
    out, _ = child.communicate(timeout=240)
    assert child.returncode == 0, out
    return out


def run_id(exp: Path) -> str:
    from legbots_core.experiment.campaign import load_runs
    from legbots_core.experiment.model import run_id as rid

    (run,) = load_runs(exp)
    return rid(run.experiment)


@pytest.fixture(scope="module")
def fault_free(cluster: ClusterHost, tmp_path_factory: pytest.TempPathFactory
               ) -> dict[str, Any]:
    """The run without faults: its ledger, and where its evaluators were mid-run."""
    base = tmp_path_factory.mktemp("multinode-ref")
    exp = base / "multinode.toml"
    exp.write_text(EXPERIMENT)
    rid = run_id(exp)
    child = submit(cluster, exp, base / "store")
    wait_for_evaluations(base / "store", rid, 1, child)
    placement: dict[str, Any] = {}
    while len(placement) < len(EVALUATORS) and child.poll() is None:  # both started
        placement = cluster.ask("placement", *(rid + e for e in EVALUATORS))
    finish(child)
    return {"rid": rid, "exp": exp, "placement": placement,
            "records": list(ledgers.read(base / "store", rid).records)}


def test_the_evaluators_run_one_on_each_worker_node(cluster: ClusterHost,
                                                    fault_free: dict[str, Any]) -> None:
    placement = fault_free["placement"]
    assert sorted(placement) == sorted(fault_free["rid"] + e for e in EVALUATORS)
    nodes = [a["node"] for a in placement.values()]
    assert sorted(nodes) == sorted(cluster.workers), "one evaluator on each worker node"
    assert cluster.head not in nodes
    evals, _ = facts(fault_free["records"])
    assert len(evals) == 20, "the whole budget"
    assert not [e for e in evals.values() if e["status"] in ("failed", "timeout")]
    assert {r["worker"] for r in fault_free["records"] if r["type"] == "evaluation"} == {0, 1}


def test_a_worker_node_lost_mid_run_loses_no_evaluation_and_tells_none_twice(
        cluster: ClusterHost, fault_free: dict[str, Any], tmp_path: Path) -> None:
    """Its evaluation is dispatched again, the run ends with the fault-free run's ledger
    (every evaluation record's facts, every generation's statistics), and the ledger
    names the death."""
    rid, store = fault_free["rid"], tmp_path / "store"
    child = submit(cluster, fault_free["exp"], store)
    wait_for_evaluations(store, rid, 2, child)
    killed = cluster.ask("kill-busy", *(rid + e for e in EVALUATORS))
    assert "error" not in killed, killed
    assert evaluations(store, rid) < 20, "the node was lost mid-run"
    finish(child)
    records = list(ledgers.read(store, rid).records)
    assert facts(records) == facts(fault_free["records"])
    evals = [r for r in records if r["type"] == "evaluation"]
    assert len(evals) == len({e["candidate_id"] for e in evals}) == 20, "each told once"
    assert records[-1]["type"] == "finished"
    died = [r for r in records if r["type"] == "worker" and r["event"] == "died"]
    assert [r["pid"] for r in died] == [killed["pid"]]
    lost = died[0]["candidate_id"]
    assert lost in {e["candidate_id"] for e in evals}, "it was running one, evaluated again"
    assert any(r["type"] == "worker" and r["event"] == "retry" and r["candidate_id"] == lost
               for r in records)
