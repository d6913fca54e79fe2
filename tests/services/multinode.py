"""A Ray cluster of several nodes on this machine, held by a child process for the tests.

Run as ``python -m tests.services.multinode``: it starts a head node with no CPUs (it
runs drivers only, as a deploy's head does) and ``--workers`` worker nodes of one CPU
each with ``ray.cluster_utils.Cluster``, every node a raylet of its own on loopback with
free ports, then prints one JSON line (``address``, ``head``, ``workers``: node ids) and
answers one JSON line per command read on stdin:

- ``placement NAME...``: ``{NAME: {"node", "pid", "state"}}`` of the named actors alive;
- ``kill-busy NAME...``: waits until one of the named evaluators runs an evaluation,
  SIGKILLs every process of its node (``remove_node(allow_graceful=False)``: the raylet,
  its agents and workers, as a machine lost), starts a replacement node (what an
  autoscaler does) and answers ``{"actor", "pid", "killed", "added"}``;
- end of input: the cluster is shut down and the process exits.

A separate process because a test process is a driver of the session's local Ray
already (``ray_cluster``), and a driver belongs to one cluster; Ray's own reaper
stops the nodes if this process is killed. Its Ray temp dir is its own (``RAY_TMPDIR``),
so no other Ray of the machine finds it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from typing import Any

import services  # noqa: F401  (loopback and one BLAS thread, before ray is imported)
from tests.support import free_port

HEALTH = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 1000,
          "health_check_timeout_ms": 5000, "health_check_failure_threshold": 3}
"""A lost node is declared dead after about 3 s (Ray's default: 5 checks 3 s apart)."""


def _evaluating(pid: int) -> bool:
    """Whether process ``pid`` runs an evaluation now (Ray titles a worker by its call)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().startswith(b"ray::Evaluator.evaluate")
    except OSError:
        return False


class Host:
    """The cluster and the commands on it."""

    def __init__(self, workers: int) -> None:
        from ray.cluster_utils import Cluster

        # The head's fixed ports (autoscaler and dashboard metrics, the dashboard agent):
        # free ones, so the session's Ray and other clusters of the machine keep theirs.
        for var in ("AUTOSCALER_METRIC_PORT", "DASHBOARD_METRIC_PORT"):
            os.environ[var] = str(free_port())
        self.cluster = Cluster(initialize_head=True, head_node_args={
            "num_cpus": 0, "include_dashboard": False,
            "dashboard_agent_listen_port": free_port(), "_system_config": HEALTH})
        self.workers = [self.cluster.add_node(num_cpus=1) for _ in range(workers)]

    def hello(self) -> dict[str, Any]:
        head = self.cluster.head_node
        assert head is not None
        return {"address": self.cluster.address, "head": head.node_id,
                "workers": [n.node_id for n in self.workers]}

    def placement(self, names: list[str]) -> dict[str, Any]:
        table = self.cluster.global_state.actor_table(None, actor_state_name="ALIVE")
        return {a["Name"]: {"node": a["Address"]["NodeID"], "pid": a["Pid"],
                            "state": a["State"]}
                for a in table.values() if a["Name"] in names}

    def kill_busy(self, names: list[str], timeout_s: float = 120.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for name, a in sorted(self.placement(names).items()):
                node = next((n for n in self.workers if n.node_id == a["node"]), None)
                if node is not None and _evaluating(a["pid"]):
                    self.cluster.remove_node(node, allow_graceful=False)
                    self.workers.remove(node)
                    added = self.cluster.add_node(num_cpus=1)
                    self.workers.append(added)
                    return {"actor": name, "pid": a["pid"], "killed": a["node"],
                            "added": added.node_id}
            time.sleep(0.02)
        return {"error": f"none of {names} evaluated within {timeout_s} s"}

    def shutdown(self) -> None:
        self.cluster.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    workers = ap.parse_args().workers
    # A temp dir of its own (short: Ray's socket paths have a length limit): Ray writes
    # the cluster's address to <temp dir>/ray/ray_current_cluster, and every ray.init()
    # without an address on this machine (another test session's embedded Ray, a user's
    # `legbots submit`) would attach to this cluster if it were /tmp/ray's.
    tmp = tempfile.mkdtemp(prefix="lbmn-", dir="/tmp")
    os.environ["RAY_TMPDIR"] = tmp
    try:
        host = Host(workers)
        try:
            print(json.dumps(host.hello()), flush=True)
            for line in sys.stdin:
                cmd, *args = line.split()
                out = host.placement(args) if cmd == "placement" else \
                    host.kill_busy(args) if cmd == "kill-busy" else {"error": f"unknown {cmd}"}
                print(json.dumps(out), flush=True)
        finally:
            host.shutdown()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
