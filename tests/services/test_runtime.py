"""The embedded Ray of `legbots submit`: loopback only, free ports, nothing left behind.

Each case runs `legbots submit` as a subprocess with a clean environment (no ``RAY_*``
variable, its own HOME, store and Ray temp dir), as a user's shell would, so that the
legbots processes have to fix their environment themselves. The processes of a run
are found by its HOME (every process of the run inherits it, reparented or not) and
by the submit process's descendants; their listening sockets are read from /proc.
"""

from __future__ import annotations

import ipaddress
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support import TINY

LEGBOTS = [sys.executable, "-c", "from services.cli.app import main; main()"]

LONG = TINY.replace("max_evaluations = 15", "max_evaluations = 2000").replace(
    "duration_s = 0.3", "duration_s = 1.0")
"""TINY made long enough to still run while the test looks at it."""

Proc = tuple[int, str]
"""A process: its pid and its start time (clock ticks since boot), against pid reuse."""


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()  # fields from the state on


def _pids() -> Iterator[int]:
    return (int(d) for d in os.listdir("/proc") if d.isdigit())


def processes(root: int, home: Path) -> set[Proc]:
    """The live processes of a run: ``root``'s descendants and whatever has its HOME."""
    parent = {}
    for pid in _pids():
        st = _stat(pid)
        if st is not None:
            parent[pid] = int(st[1])
    tree, todo = set(), [root]
    while todo:
        p = todo.pop()
        tree.add(p)
        todo += [c for c, pp in parent.items() if pp == p and c not in tree]
    needle = f"HOME={home}".encode()
    for pid in parent:
        try:
            if needle in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
                tree.add(pid)
        except OSError:
            pass
    out = set()
    for pid in tree:
        st = _stat(pid)
        if st is not None and st[0] not in ("Z", "X"):
            out.add((pid, st[19]))
    return out


def alive(procs: set[Proc]) -> set[Proc]:
    """Those of ``procs`` still running (same pid and start time, not a zombie)."""
    out = set()
    for pid, start in procs:
        st = _stat(pid)
        if st is not None and st[19] == start and st[0] not in ("Z", "X"):
            out.add((pid, start))
    return out


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    return ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))


def listeners(pid: int) -> list[tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]]:
    """The TCP sockets ``pid`` listens on: (address, port), from /proc/PID/net/tcp{,6}."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    except OSError:
        return []
    out = []
    for table in ("tcp", "tcp6"):
        try:
            rows = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if f[3] == "0A" and f[9] in inodes:  # 0A: LISTEN
                host, port = f[1].split(":")
                out.append((_address(host), int(port, 16)))
    return out


def on_loopback(addr: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    mapped = getattr(addr, "ipv4_mapped", None)
    return addr.is_loopback or (mapped is not None and mapped.is_loopback)


class Submit:
    """`legbots submit` of one experiment in a subprocess, with a clean environment."""

    def __init__(self, tmp_path: Path, experiment: str, *args: str) -> None:
        self.home = tmp_path / "home"
        self.home.mkdir(parents=True)
        self.store = tmp_path / "store"
        exp = tmp_path / "exp.toml"
        exp.write_text(experiment)
        # Short: Ray's AF_UNIX socket paths under it must stay within 107 bytes.
        self.ray_dir = Path(tempfile.mkdtemp(prefix="lbrt-", dir="/tmp"))
        env = {k: v for k, v in os.environ.items()
               if not k.startswith("RAY_") and k != "LEGBOTS_RAY_SESSION"}
        env.update(HOME=str(self.home), RAY_TMPDIR=str(self.ray_dir),
                   PYTHONPATH=os.pathsep.join(sys.path))
        self.proc = subprocess.Popen([*LEGBOTS, "submit", str(exp), "--store", str(self.store),
                                      "--quiet", *args], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)

    def processes(self) -> set[Proc]:
        return processes(self.proc.pid, self.home)

    def evaluated(self) -> bool:
        """Whether the ledger holds an evaluation."""
        # the record's type, not '"score"': the run record's experiment has task.score
        return any('"type":"evaluation"' in f.read_text()
                   for f in self.store.glob("runs/*/ledger.jsonl"))

    def wait_for(self, what: str, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        check = {"evaluation": self.evaluated, "ray": self._ray_started}[what]
        while not check():
            if self.proc.poll() is not None:
                out, err = self.proc.communicate()
                pytest.fail(f"submit ended ({self.proc.returncode}) before {what}:\n{out}\n{err}")
            assert time.monotonic() < deadline, f"no {what} after {timeout_s} s"
            time.sleep(0.05)

    def _ray_started(self) -> bool:
        return any("gcs_server" in _cmdline(pid) for pid, _ in self.processes())

    def communicate(self, timeout_s: float = 120.0) -> tuple[str, str]:
        return self.proc.communicate(timeout=timeout_s)

    def close(self) -> None:
        """Kill whatever of the run is left (a failed case must not leak processes)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()
        for pid, _ in alive(self.processes()):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        shutil.rmtree(self.ray_dir, ignore_errors=True)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def gone_within(procs: set[Proc], timeout_s: float) -> set[Proc]:
    """Poll until every process of ``procs`` has exited; returns those still running."""
    deadline = time.monotonic() + timeout_s
    left = alive(procs)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = alive(left)
    return left


def describe(procs: set[Proc]) -> list[str]:
    return sorted(f"{pid} {_cmdline(pid)[:80]}" for pid, _ in procs)


@pytest.fixture
def submit_factory(tmp_path: Path) -> Iterator[type[Submit]]:
    made: list[Submit] = []

    class Tracked(Submit):
        def __init__(self, *args: str, experiment: str = TINY) -> None:
            super().__init__(tmp_path / f"s{len(made)}", experiment, *args)
            made.append(self)

    yield Tracked
    for s in made:
        s.close()


def hold(port: int) -> socket.socket | None:
    """Listen on 127.0.0.1:``port`` (None: something else already does, which serves too)."""
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.close()
        return None
    s.listen()
    return s


@pytest.mark.slow
def test_every_listener_is_on_loopback_and_a_killed_submit_leaves_nothing(
        submit_factory: type[Submit]) -> None:
    run = submit_factory(experiment=LONG)  # with the dashboard: its agents are covered
    run.wait_for("evaluation")
    procs = run.processes()
    found = [(pid, _cmdline(pid)[:60], addr, port) for pid, _ in procs
             for addr, port in listeners(pid)]
    # GCS, raylet (2), driver, 2 evaluators, dashboard (+ metrics), dashboard agent,
    # runtime-env agent, autoscaler metrics: at least ten, so the case sees something.
    assert len(found) >= 10, found
    assert [f for f in found if not on_loopback(f[2])] == [], found

    procs |= run.processes()
    run.proc.send_signal(signal.SIGKILL)
    run.proc.wait()
    left = gone_within(procs, timeout_s=10.0)
    assert left == set(), describe(left)


@pytest.mark.slow
def test_a_ctrl_c_while_ray_starts_says_so_and_leaves_nothing(
        submit_factory: type[Submit]) -> None:
    run = submit_factory()
    run.wait_for("ray")
    procs = run.processes()
    run.proc.send_signal(signal.SIGINT)
    out, err = run.communicate()
    procs |= run.processes()
    assert run.proc.returncode == 130, out + err
    assert "interrupted while starting Ray" in err and "Traceback" not in err + out, err
    left = gone_within(procs, timeout_s=10.0)
    assert left == set(), describe(left)


@pytest.mark.slow
def test_a_busy_default_dashboard_port_gives_the_dashboard_another(
        submit_factory: type[Submit]) -> None:
    # As if another run held 8265 and the dashboard agent's fixed 52365.
    held = [hold(8265), hold(52365)]
    try:
        run = submit_factory()
        out, err = run.communicate()
    finally:
        for s in held:
            if s is not None:
                s.close()
    assert run.proc.returncode == 0, out + err
    url = re.search(r"Ray dashboard: http://127\.0\.0\.1:(\d+)", out)
    assert url is not None, out
    assert int(url.group(1)) != 8265
    assert "15 evaluations" in out


def test_an_explicit_busy_dashboard_port_is_one_line_and_exit_2(
        submit_factory: type[Submit]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        run = submit_factory("--dashboard-port", str(port))
        out, err = run.communicate()
    assert run.proc.returncode == 2, out + err
    lines = [ln for ln in err.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and str(port) in lines[0], err
    assert "Traceback" not in out + err


def run_child(code: str, announced: str | None = None) -> subprocess.CompletedProcess[str]:
    """``code`` in a fresh Python with no ``RAY_*`` variable and a Ray temp dir of its own
    (short: Ray's socket paths must fit), where ``announced`` is, when given, the address
    of the cluster Ray's temp dir names as the one started last."""
    ray_dir = Path(tempfile.mkdtemp(prefix="lbrt-", dir="/tmp"))
    try:
        if announced is not None:
            (ray_dir / "ray").mkdir()
            (ray_dir / "ray" / "ray_current_cluster").write_text(announced)
        env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        env.update(RAY_TMPDIR=str(ray_dir), PYTHONPATH=os.pathsep.join(sys.path))
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, timeout=120)
    finally:
        shutil.rmtree(ray_dir, ignore_errors=True)


@pytest.mark.slow
def test_an_embedded_ray_is_started_even_where_a_cluster_is_announced_and_stops_whole(
        ) -> None:
    """Ray's temp dir names the cluster `ray start` (or a test cluster) started last, and a
    ``ray.init()`` without an address attaches to it: the embedded Ray asks for a new one.
    Here the announced cluster is gone (nothing listens at its address).

    It starts no log monitor (whose output nothing reads), and once started nothing of it
    has ended. Its shutdown kills the autoscaler monitor first (``ray.shutdown`` would give it a
    second it always used up, docs/sim-speed.md): the monitor is gone while every other
    process of the cluster still runs and the cluster still serves; after ``shutdown``
    none of them runs. Ray's process table is an internal: this fails if it changes."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = f"127.0.0.1:{s.getsockname()[1]}"
    child = ("from services import actors\n"
             "import ray\n"
             "from ray._private import worker\n"
             "rt = actors.connect(num_cpus=1, dashboard=False)\n"
             "print(rt.embedded, rt.address)\n"
             "procs = {t: [i.process for i in infos]\n"
             "         for t, infos in worker._global_node.all_processes.items()}\n"
             "print('started', sorted(t for t, ps in procs.items()\n"
             "                        if any(p.poll() is not None for p in ps)))\n"
             "actors._stop_autoscaler_monitor()\n"
             "print('monitor', [p.poll() is not None for p in procs['monitor']])\n"
             "print('types', sorted(procs))\n"
             "print('ended', sorted(t for t, ps in procs.items() if t != 'monitor'\n"
             "                      and any(p.poll() is not None for p in ps)))\n"
             "print('serves', ray.get(ray.put(7)))\n"
             "actors.shutdown(rt)\n"
             "print('after', sorted(t for t, ps in procs.items()\n"
             "                      if any(p.poll() is None for p in ps)))\n")
    out = run_child(child, announced=dead)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    embedded, address = lines[-7].split()
    assert embedded == "True" and address != dead
    assert lines[-6] == "started []", out.stdout
    assert lines[-5] == "monitor [True]", out.stdout
    assert "'gcs_server'" in lines[-4] and "'raylet'" in lines[-4], out.stdout
    assert "'log_monitor'" not in lines[-4], out.stdout
    assert lines[-3] == "ended []", out.stdout  # the monitor alone
    assert lines[-2] == "serves 7", out.stdout
    assert lines[-1] == "after []", out.stdout


@pytest.mark.slow
def test_an_embedded_rays_worker_logs_read_through_its_dashboard_without_the_log_monitor(
        ) -> None:
    """The embedded Ray starts no log monitor (nothing reads what it publishes to drivers,
    docs/sim-speed.md): a worker's output is still there for the dashboard, ``ray logs``
    and Ray's state API, which read the node's log files through the dashboard agent.
    Its dashboard starts beside the raylet: it has not registered yet when the raylet
    starts (a counting wrapper around Ray's own ``start_raylet``), and it serves.

    The agent serves them on a fixed port (52365) that ``ray.init`` cannot move; here it is
    held (by this test, or by the suite's own Ray, as by another run on the machine), and
    the embedded Ray gives its agent a free one instead."""
    child = ("import time\n"
             "import services\n"
             "import ray\n"
             "from ray._private import worker\n"
             "from ray.util.state import get_log, list_logs\n"
             "from services import actors\n"
             "import threading\n"
             "from ray._private import services as ray_services\n"
             "start_raylet = ray_services.start_raylet\n"
             "beside = []\n"
             "def counted(*args, **kwargs):\n"
             "    beside.append(any(t.name == 'legbots-ray-dashboard'\n"
             "                      for t in threading.enumerate()))\n"
             "    return start_raylet(*args, **kwargs)\n"
             "ray_services.start_raylet = counted\n"
             "rt = actors.connect(num_cpus=1, dashboard=True, dashboard_port=0)\n"
             "print('raylet beside the dashboard', beside, rt.dashboard_url is not None)\n"
             "print('log monitor', 'log_monitor' in worker._global_node.all_processes)\n"
             "port = worker._global_node.address_info['dashboard_agent_listen_port']\n"
             "print('agent port moved', port != 52365)\n"
             "@ray.remote\n"
             "def say():\n"
             "    print('legbots-worker-line', flush=True)\n"
             "ray.get(say.remote())\n"
             "node = ray.get_runtime_context().get_node_id()\n"
             "def read():\n"
             "    names = list_logs(address=rt.address, node_id=node)['worker_out']\n"
             "    return [ln for name in names\n"
             "            for ln in get_log(address=rt.address, filename=name, node_id=node)]\n"
             "deadline = time.monotonic() + 60\n"
             "while True:  # the agent's log service answers once it has registered\n"
             "    try:\n"
             "        lines = read()\n"
             "        break\n"
             "    except Exception:\n"
             "        if time.monotonic() > deadline:\n"
             "            raise\n"
             "        time.sleep(0.5)\n"
             "print('read', sum('legbots-worker-line' in ln for ln in lines))\n"
             "actors.shutdown(rt)\n")
    held = hold(52365)  # None: something else holds it already, which serves too
    try:
        out = run_child(child)
    finally:
        if held is not None:
            held.close()
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines()[-4:] == ["raylet beside the dashboard [True] True",
                                            "log monitor False", "agent port moved True",
                                            "read 1"], out.stdout


@pytest.mark.slow
def test_a_dashboard_failing_to_start_fails_the_start_after_the_raylet_and_leaves_nothing(
        ) -> None:
    """The dashboard starts in a thread beside the raylet (services.actors._lean_head_node):
    its failure is still ``ray.init``'s, raised once the raylet has started, and what had
    started is stopped. The failure is Ray's own function made to raise (the real GCS and
    raylet run); the child then waits for every process of its Ray temp dir to end."""
    child = ("import os, time\n"
             "from services import actors\n"
             "from ray._private import services as ray_services\n"
             "calls = []\n"
             "start_raylet = ray_services.start_raylet\n"
             "def counted(*args, **kwargs):\n"
             "    calls.append('raylet')\n"
             "    return start_raylet(*args, **kwargs)\n"
             "def failing(*args, **kwargs):\n"
             "    time.sleep(1.0)  # the raylet starts meanwhile\n"
             "    calls.append('dashboard')\n"
             "    raise RuntimeError('legbots-test: no dashboard')\n"
             "ray_services.start_raylet = counted\n"
             "ray_services.start_api_server = failing\n"
             "try:\n"
             "    actors.connect(num_cpus=1, dashboard=True, dashboard_port=0)\n"
             "except RuntimeError as e:\n"
             "    print('raised', e, calls)\n"
             "mine = os.environ['RAY_TMPDIR']\n"
             "def left():\n"
             "    out = []\n"
             "    for pid in filter(str.isdigit, os.listdir('/proc')):\n"
             "        try:\n"
             "            cmd = open(f'/proc/{pid}/cmdline', 'rb').read()\n"
             "        except OSError:\n"
             "            continue\n"
             "        if int(pid) != os.getpid() and mine.encode() in cmd:\n"
             "            out.append(pid)\n"
             "    return out\n"
             "deadline = time.monotonic() + 20\n"
             "while left() and time.monotonic() < deadline:\n"
             "    time.sleep(0.2)\n"
             "print('left', left())\n")
    out = run_child(child)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines()[-2:] == [
        "raised legbots-test: no dashboard ['raylet', 'dashboard']", "left []"], out.stdout


@pytest.mark.slow
def test_a_ctrl_c_stops_every_run_of_a_campaign_and_a_resubmit_ends_them_as_uninterrupted(
        ray_cluster: Any, submit_factory: type[Submit], tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from services.cli.app import app
    from store import ledger as ledgers
    from tests.services.test_cli_submit import TINY_CAMPAIGN

    campaign = TINY_CAMPAIGN.replace("max_evaluations = 15", "max_evaluations = 40")
    run = submit_factory("--no-dashboard", experiment=campaign)
    run.wait_for("evaluation")
    run.proc.send_signal(signal.SIGINT)
    out, err = run.communicate()
    assert run.proc.returncode == 130, out + err
    assert out.count("stopped at a resumable point") == 2, out  # both runs, at once
    rids = ledgers.runs(run.store)
    assert len(rids) == 2, (rids, sorted(p.name for p in (run.store / "runs").iterdir()), out)
    cut = {rid: len([r for r in ledgers.read(run.store, rid).records
                     if r["type"] == "evaluation"]) for rid in rids}
    assert sum(cut.values()) < 80, cut
    reference = tmp_path / "reference.toml"
    reference.write_text(campaign)
    cli = CliRunner()
    args = ["--quiet", "--no-dashboard"]
    for store, file in ((tmp_path / "ref-store", reference),
                        (run.store, tmp_path / "s0" / "exp.toml")):
        r = cli.invoke(app, ["submit", str(file), "--store", str(store), *args])
        assert r.exit_code == 0, r.output
    for rid in rids:
        def evals(root: Path, rid: str = rid) -> dict[str, Any]:
            return {r["candidate_id"]: r["scores"] for r in ledgers.verify(root, rid).records
                    if r["type"] == "evaluation"}

        resumed, ref = evals(run.store), evals(tmp_path / "ref-store")
        assert resumed == ref and len(ref) >= 30  # nothing told twice, the same result
