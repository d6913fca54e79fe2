"""A run on a Ray cluster of three nodes on this machine: a head and two worker nodes.

The cluster is held by a child process (tests/services/multinode.py); the run is the
entrypoint of deploy/kuberay/rayjob.yaml (``legbots submit``) attached to it through
``RAY_ADDRESS`` with its store in ``LEGBOTS_STORE``, as a Ray Job's driver runs on a
head. The head has no CPUs, each worker node one, so the two evaluators can only run
one on each worker node. Killing a worker node mid-run kills the raylet, the agents and
the evaluator on it at once (a machine lost); Ray restarts the evaluator on the node
that replaces it while the other one goes on. Both worker nodes compile through one
store, a directory or an S3 root: what one compiled, the other finds.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import pytest
import yaml

from store import ledger as ledgers
from tests.services.test_service import facts
from tests.support import TINY, free_endpoint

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

    def __init__(self, home: Path) -> None:
        # A home of its own: Ray keeps the cluster's token in ~/.ray (the drivers get it)
        self.env = {**os.environ, "HOME": str(home)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.services.multinode", "--workers", "2"], cwd=REPO,
            env=self.env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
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
        answer = self._answer()
        if words[0] == "kill-busy" and "added" in answer:  # a node replaced another
            self.workers = [n for n in self.workers if n != answer["killed"]] + [answer["added"]]
        return answer

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ClusterHost]:
    host = ClusterHost(tmp_path_factory.mktemp("multinode-home"))
    try:
        yield host
    finally:
        host.close()


def rayjob_command(exp: Path) -> list[str]:
    """deploy/kuberay/rayjob.yaml's entrypoint, as the head's shell runs it, on ``exp``:
    the campaign file replaced by ``exp`` and the hub's fixed port (7447, the deploy's)
    by a free one; ``$LEGBOTS_RAY_NODE_IP`` is this machine's loopback."""
    job = yaml.safe_load((REPO / "deploy" / "kuberay" / "rayjob.yaml").read_text())
    argv = shlex.split(job["spec"]["entrypoint"])
    assert argv[:2] == ["legbots", "submit"] and argv[2].endswith(".toml")
    port = free_endpoint().rsplit(":", 1)[1]
    return [str(BIN / "legbots"), "submit", str(exp), *(
        a.replace("$LEGBOTS_RAY_NODE_IP", "127.0.0.1").replace(":7447", f":{port}")
        for a in argv[3:])]


def submit(cluster: ClusterHost, exp: Path, store: Path) -> subprocess.Popen[str]:
    """The RayJob's entrypoint as the driver on the cluster, its store in
    ``LEGBOTS_STORE`` as the pods have it (a Ray Job's driver is a process on the head
    attached through ``RAY_ADDRESS``)."""
    env = {**cluster.env, "RAY_ADDRESS": cluster.address, "LEGBOTS_STORE": str(store)}
    return subprocess.Popen(rayjob_command(exp), cwd=REPO, env=env, stdout=subprocess.PIPE,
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
    out = finish(child)
    assert "32 workers asked, the cluster has 2 CPUs: using 2" in out  # the RayJob's --workers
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
    finish(child)
    records = list(ledgers.read(store, rid).records)
    assert facts(records) == facts(fault_free["records"])
    evals = [r for r in records if r["type"] == "evaluation"]
    assert len(evals) == len({e["candidate_id"] for e in evals}) == 20, "each told once"
    assert records[-1]["type"] == "finished"
    died = [r for r in records if r["type"] == "worker" and r["event"] == "died"]
    assert [r["pid"] for r in died] == [killed["pid"]]
    lost = died[0]["candidate_id"]
    if lost is None:
        # The process title still said ``evaluate`` while its record was already on its
        # way (the call had just ended): the node died idle, and a call sent to it since
        # is sent again without counting a death against its candidate.
        assert all(r["deaths"] == 0 for r in records
                   if r["type"] == "worker" and r["event"] == "retry")
        return
    assert lost in {e["candidate_id"] for e in evals}, "lost mid-evaluation, evaluated again"
    assert any(r["type"] == "worker" and r["event"] == "retry" and r["candidate_id"] == lost
               for r in records)


STORE_PROBE = """
import json, sys
import ray
from services import actors
from services.evaluation import EvalRequest
actors.connect(sys.argv[1])
env = {"LEGBOTS_STORE": sys.argv[2], **json.loads(sys.argv[3])}
remote = actors.Evaluator.options(runtime_env={"env_vars": env})
a, b = remote.remote("store-probe", 0), remote.remote("store-probe", 1)  # one CPU per node
request = EvalRequest("c0", "r01", {"L1": 47.0}, {}, "walk", 0.2, {"backlash": False})
out = []
for actor in (a, b):  # one after the other: b's node finds what a's node compiled
    rec = ray.get(actor.evaluate.remote(request))
    ray.get(actor.close.remote())  # writes its store counters
    out.append({"pid": ray.get(actor.pid.remote()), "status": rec.status.value,
                "robot": rec.robot_address})
nodes = {i["Pid"]: i["Address"]["NodeID"] for i in ray._private.state.actors().values()
         if i["State"] == "ALIVE"}
print(json.dumps([{**o, "node": nodes[o["pid"]]} for o in out]))
"""
"""Two evaluators, one on each worker node, evaluate the same robot in turn through one
store and write their counters; prints where each ran and what it evaluated."""


def test_a_robot_compiled_on_one_node_is_a_store_hit_on_another(
        cluster: ClusterHost, store_url: tuple[str, dict[str, str]]) -> None:
    """One store for every node, a directory and an S3 root (the local moto server): the
    first node's evaluator compiles (misses, builds), the other's finds everything there
    (hits only), as each process's counters in the store say."""
    from store import maintenance
    from store.artifacts import open_store

    url, env = store_url
    options = env.get("LEGBOTS_STORE_OPTIONS")
    child_env = {k: v for k, v in env.items() if k != "LEGBOTS_STORE_OPTIONS"}
    out = subprocess.run([sys.executable, "-c", STORE_PROBE, cluster.address, url,
                          json.dumps({"LEGBOTS_STORE_OPTIONS": options} if options else {})],
                         cwd=REPO, env={**cluster.env, **child_env}, capture_output=True,
                         text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-3000:]
    first, second = json.loads(out.stdout.strip().splitlines()[-1])
    assert {first["node"], second["node"]} == set(cluster.workers), "one on each worker node"
    assert first["status"] == second["status"] == "ok" and first["robot"] == second["robot"]
    store = open_store(url, json.loads(options) if options else None)
    by_pid = {}
    for name in store.root.children("stats"):
        pid = int(name.split("-")[-2])  # <host>-<pid>-<started ns>.json
        by_pid[pid] = json.loads(store.root.read_many([f"stats/{name}"])[f"stats/{name}"])
    built, found = by_pid[first["pid"]], by_pid[second["pid"]]
    assert built["misses"] > 0 and built["build_s"] > 0, built
    assert found["hits"] > 0 and found["misses"] == 0 and found["build_s"] == 0, found
    assert maintenance.summary(store).stats.hits >= found["hits"]  # what `store info` sums
