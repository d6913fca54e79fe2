"""Ray: the local runtime, the evaluator actors and a fault-tolerant pool (ray's only home).

Evaluator actors are thin shells over :func:`services.evaluation.evaluate_request`.
They restart when their process dies (``max_restarts=-1``); the call in flight
then fails with a ``RayActorError`` and the pool dispatches the same request
again, to whichever actor is free: evaluations are deterministic, so a retry
gives the same record, and the pool returns each candidate exactly once.
Actors are recycled (replaced by fresh processes) after a number of evaluations,
against the slow leaks of long-lived PyBullet processes.

Loopback by default: ``services/__init__.py`` fixes Ray's environment before ray
is imported (see there), so Ray advertises 127.0.0.1 and its servers listen there;
the dashboard listens on 127.0.0.1 too, and usage stats are off. An embedded Ray
takes free ports (the dashboard 8265 when free), and a watchdog
(:mod:`services.watchdog`) stops its processes when the driver ends, however it ends.
"""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import ray
from ray._private import ray_constants
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError
from ray.util.metrics import Counter, Gauge, Histogram

import services
from legbots_core.errors import LegbotsError
from legbots_core.scores import PENALTIES, Status
from services import watchdog
from services.evaluation import EvalRequest, WorkerContext, evaluate_request
from services.streaming import StreamError, WorkerStream

NAMESPACE = "legbots"
LOOPBACK_ENV = {services.RAY_CLUSTER_ENV: "0", "RAY_USAGE_STATS_ENABLED": "0"}
DEFAULT_DASHBOARD_PORT = 8265
FIXED_PORT_ENV = ("DASHBOARD_METRIC_PORT", "AUTOSCALER_METRIC_PORT")
"""Ray's metrics servers of the dashboard and the autoscaler, on fixed ports (44227,
44217) unless these name others: a second embedded Ray would find them taken."""


def loopback_environment() -> None:
    """Check that Ray read the environment ``services`` fixed (ray imported after it).

    Raises:
        LegbotsError: ray was imported before ``services`` with another
            ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``: Ray would listen elsewhere.
    """
    wanted = os.environ.get(services.RAY_CLUSTER_ENV) == "1"
    if bool(ray_constants.ENABLE_RAY_CLUSTER) != wanted:
        raise LegbotsError(
            f"ray was imported before legbots' services with {services.RAY_CLUSTER_ENV}="
            f"{int(bool(ray_constants.ENABLE_RAY_CLUSTER))}: Ray reads it once, at import. "
            f"Import services (or set {services.NODE_IP_ENV}) before ray")


@dataclass(frozen=True)
class Runtime:
    """Where the driver is connected.

    Attributes:
        address: GCS address of the cluster.
        dashboard_url: the dashboard's URL, or None without one.
        embedded: this process started the cluster (and stops it).
        watchdog: the watchdog of an embedded cluster (see :mod:`services.watchdog`).
    """

    address: str
    dashboard_url: str | None
    embedded: bool
    watchdog: subprocess.Popen[bytes] | None = field(default=None, compare=False, repr=False)


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a listening socket can bind ``host:port`` now."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_port(host: str = "127.0.0.1") -> int:
    """A port nothing listens on now (the kernel's pick)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def connect(address: str | None = None, *, num_cpus: int | None = None, dashboard: bool = True,
            dashboard_port: int | None = None) -> Runtime:
    """Attach to a cluster (``address``, or ``RAY_ADDRESS`` inside a Ray job) or start one.

    Args:
        address: a cluster address; None starts an embedded local Ray unless the
            process runs inside a Ray job.
        num_cpus: CPUs of an embedded cluster (default: all).
        dashboard: start the dashboard with an embedded cluster (needs ray[default]).
        dashboard_port: its port on 127.0.0.1; None or 0: 8265 when free, else the
            next free one (Ray tries 50).

    Raises:
        LegbotsError: ``dashboard_port`` is taken, or ray was imported too early.
        KeyboardInterrupt: during start-up, once what had started is stopped.
    """
    loopback_environment()
    if ray.is_initialized():
        ctx = ray.get_runtime_context()
        return Runtime(ctx.gcs_address, None, False)
    if address is None and "RAY_ADDRESS" not in os.environ:
        return _start_embedded(num_cpus, dashboard, dashboard_port or None)
    info = ray.init(address=address, namespace=NAMESPACE, log_to_driver=False,
                    configure_logging=False)
    return Runtime(info.address_info["gcs_address"], info.dashboard_url or None, False)


def _start_embedded(num_cpus: int | None, dashboard: bool, dashboard_port: int | None) -> Runtime:
    """``ray.init`` a local cluster on free ports, its processes marked for the watchdog."""
    if dashboard and dashboard_port is not None and not port_is_free(dashboard_port):
        raise LegbotsError(f"dashboard port {dashboard_port} is in use on 127.0.0.1 "
                           "(0 picks a free one)")  # short: one line on a terminal
    node_ip = os.environ.get(services.NODE_IP_ENV, "").strip()
    token = secrets.token_hex(8)
    dog = subprocess.Popen([sys.executable, "-I", watchdog.__file__, token],
                           stdin=subprocess.PIPE, start_new_session=True,
                           env={k: v for k, v in os.environ.items() if k != watchdog.MARK})
    # Inherited by everything ray.init starts, and only by that (removed after).
    session_env = {watchdog.MARK: token, **{var: str(free_port()) for var in FIXED_PORT_ENV
                                            if var not in os.environ}}
    os.environ.update(session_env)
    try:
        info = ray.init(num_cpus=num_cpus, include_dashboard=dashboard,
                        dashboard_host="127.0.0.1", dashboard_port=dashboard_port,
                        namespace=NAMESPACE, log_to_driver=False, configure_logging=False,
                        _node_ip_address=None if node_ip in services.LOOPBACK_HOSTS else node_ip)
    except BaseException:  # Ctrl-C or a failed start: stop what had started
        if ray.is_initialized():
            ray.shutdown()
        _stop_watchdog(dog)
        raise
    finally:
        for var in session_env:
            os.environ.pop(var, None)
    url = info.dashboard_url or None
    return Runtime(info.address_info["gcs_address"], f"http://{url}" if url else None, True, dog)


def cluster_cpus() -> int:
    """CPUs of the connected cluster (evaluator actors take one each)."""
    return int(ray.cluster_resources().get("CPU", 1))


def shutdown(rt: Runtime) -> None:
    """Disconnect (and stop an embedded cluster, then whatever of it is left)."""
    if ray.is_initialized():
        ray.shutdown()
    if rt.watchdog is not None:
        _stop_watchdog(rt.watchdog)


def _stop_watchdog(dog: subprocess.Popen[bytes], timeout_s: float = 15.0) -> None:
    """Close the watchdog's pipe (it reaps the session's processes) and wait for it."""
    if dog.stdin is not None:
        dog.stdin.close()
    try:
        dog.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:  # it keeps reaping on its own
        pass


@ray.remote(max_restarts=-1, max_task_retries=0, num_cpus=1)
class Evaluator:
    """One worker process: one PyBullet client at a time, compiled robots kept by key."""

    def __init__(self, run_id: str, index: int, stream_endpoint: str | None = None,
                 stream_rates: Mapping[str, float] | None = None) -> None:
        self.stream = _worker_stream(stream_endpoint, run_id, index, stream_rates or {})
        self.ctx = WorkerContext() if self.stream is None else self.stream.context
        self.run_id, self.index = run_id, index
        tags = {"run": run_id}
        keys = ("run",)
        self.m_evals = Counter("legbots_evaluations", "Evaluations finished", keys)
        self.m_seconds = Histogram("legbots_evaluation_seconds", "Wall time of one evaluation",
                                   [0.1, 0.25, 0.5, 1, 2, 4, 8, 16, 32], keys)
        self.m_hits = Counter("legbots_robot_cache_hits", "Compiled robots reused", keys)
        self.m_misses = Counter("legbots_robot_cache_misses", "Robots compiled", keys)
        for m in (self.m_evals, self.m_seconds, self.m_hits, self.m_misses):
            m.set_default_tags(tags)

    def evaluate(self, request: Mapping[str, Any]) -> dict[str, Any]:
        """Run one request (see services.evaluation)."""
        hits, misses = self.ctx.hits, self.ctx.misses
        if self.stream is None:
            rec = evaluate_request(EvalRequest.from_dict(request), self.ctx)
        else:
            with self.stream.evaluation(request) as frames:
                rec = evaluate_request(EvalRequest.from_dict(request), self.ctx, frames.on_frame)
                frames.end({k: rec.get(k) for k in ("score", "status", "robot_address")})
        self.m_evals.inc()
        self.m_seconds.observe(rec["timings_s"].get("total_s", 0.0))
        if self.ctx.hits > hits:
            self.m_hits.inc(self.ctx.hits - hits)
        if self.ctx.misses > misses:
            self.m_misses.inc(self.ctx.misses - misses)
        rec["worker"] = self.index
        return rec

    def pid(self) -> int:
        """The worker's process id (tests kill it)."""
        return os.getpid()

    def close(self) -> None:
        """Close the worker's zenoh session (before the actor is killed)."""
        if self.stream is not None:
            self.stream.close()
            self.stream = None


def _worker_stream(ep: str | None, run_id: str, index: int,
                   rates: Mapping[str, float]) -> WorkerStream | None:
    """The worker's live stream, or None when not streaming or no hub listens (best effort).

    ``rates`` may hold ``rate_hz`` and ``max_wall_hz`` (see services.streaming)."""
    if ep is None:
        return None
    try:
        return WorkerStream(ep, run_id, index, **{k: float(v) for k, v in rates.items()
                                                 if k in ("rate_hz", "max_wall_hz")})
    except StreamError:
        return None


def _failed(request: Mapping[str, Any], error: str) -> dict[str, Any]:
    """The record of a request whose worker raised or kept dying (not memoized: retried
    when the run resumes)."""
    return {"candidate_id": request["candidate_id"], "score": PENALTIES[Status.FAILED],
            "status": Status.FAILED.value, "terms": {}, "timings_s": {}, "error": error,
            "seed": request.get("seed"), "robot_address": None, "memo_key": None}


class EvaluatorPool:
    """A fixed number of named evaluator actors and a dispatcher over them.

    Args:
        run_id: names the actors ``<run_id>-eval-<k>`` in the legbots namespace.
        workers: number of actors (one CPU each).
        recycle_after: replace an actor by a fresh process after this many evaluations.
        max_attempts: a request whose worker died this many times is recorded as failed.
        stream_endpoint: zenoh hub the workers publish live states to (None: no streaming).
        stream_rates: ``rate_hz`` and ``max_wall_hz`` of the workers' frames (the
            experiment's ``[streaming]``; missing: the defaults).
        store_root: the artifact store the workers compile parts through (their
            ``LEGBOTS_STORE``; None: the workers' default).
    """

    def __init__(self, run_id: str, workers: int, recycle_after: int = 500,
                 max_attempts: int = 5, stream_endpoint: str | None = None,
                 store_root: str | None = None,
                 stream_rates: Mapping[str, float] | None = None) -> None:
        self.run_id, self.recycle_after, self.max_attempts = run_id, recycle_after, max_attempts
        self.stream_endpoint = stream_endpoint
        self.stream_rates = dict(stream_rates or {})
        env = {"OPENBLAS_NUM_THREADS": "1"}  # small BLAS calls: threads only contend
        if store_root is not None:
            env["LEGBOTS_STORE"] = str(store_root)
        if os.environ.get("LEGBOTS_STORE_OPTIONS"):  # an object store's credentials/endpoint
            env["LEGBOTS_STORE_OPTIONS"] = os.environ["LEGBOTS_STORE_OPTIONS"]
        self.runtime_env: dict[str, Any] = {"env_vars": env}
        self.actors = [self._spawn(k) for k in range(workers)]
        self.done_by = [0] * workers
        self.lost = 0
        self.best = Gauge("legbots_best_score", "Best score so far", ("run",))
        self.best.set_default_tags({"run": run_id})
        self.evals_total = Counter("legbots_coordinator_evaluations",
                                   "Evaluations collected by the coordinator", ("run",))
        self.evals_total.set_default_tags({"run": run_id})

    def _spawn(self, k: int) -> Any:
        name = f"{self.run_id}-eval-{k}"
        try:  # a leftover from a killed coordinator: replace it
            ray.kill(ray.get_actor(name, namespace=NAMESPACE), no_restart=True)
        except ValueError:
            pass
        return Evaluator.options(name=name, namespace=NAMESPACE,
                                 runtime_env=self.runtime_env).remote(
            self.run_id, k, self.stream_endpoint, self.stream_rates)

    def pids(self) -> list[int]:
        """Process ids of the actors."""
        return list(ray.get([a.pid.remote() for a in self.actors]))

    def run(self, requests: Iterable[Mapping[str, Any]],
            on_result: Callable[[dict[str, Any]], None] | None = None) -> dict[str, dict[str, Any]]:
        """Evaluate every request; results by candidate id, each exactly once.

        Results are collected as they complete (any order); a worker that dies
        mid-evaluation is restarted by Ray and its request dispatched again.
        """
        queue = deque(dict(r) for r in requests)
        attempts: dict[str, int] = {}
        idle = deque(range(len(self.actors)))
        pending: dict[Any, tuple[int, dict[str, Any]]] = {}
        out: dict[str, dict[str, Any]] = {}
        while queue or pending:
            while queue and idle:
                k = idle.popleft()
                req = queue.popleft()
                pending[self.actors[k].evaluate.remote(req)] = (k, req)
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                k, req = pending.pop(ref)
                cid = req["candidate_id"]
                try:
                    rec = ray.get(ref)
                except RayActorError:
                    self.lost += 1
                    attempts[cid] = attempts.get(cid, 0) + 1
                    if attempts[cid] < self.max_attempts:
                        queue.appendleft(req)
                        idle.append(k)
                        continue
                    rec = _failed(req, f"worker died {attempts[cid]} times")
                except RayTaskError as e:  # a bug in the worker: record, do not crash the run
                    rec = _failed(req, f"{type(e).__name__}: {e}")
                if cid not in out:
                    out[cid] = rec
                    self.evals_total.inc()
                    if on_result is not None:
                        on_result(rec)
                self.done_by[k] += 1
                idle.append(k)
        self._recycle()
        return out

    def set_best(self, score: float) -> None:
        """Publish the best score as a Ray metric."""
        self.best.set(score)

    def _recycle(self) -> None:
        for k, n in enumerate(self.done_by):
            if n >= self.recycle_after:
                _close_actors([self.actors[k]])
                ray.kill(self.actors[k], no_restart=True)
                self.actors[k] = self._spawn(k)
                self.done_by[k] = 0

    def close(self) -> None:
        """Close the actors' zenoh sessions, then kill the actors."""
        _close_actors(self.actors)
        for a in self.actors:
            try:
                ray.kill(a, no_restart=True)
            except Exception:  # already gone
                pass


def _close_actors(actors: list[Any], timeout_s: float = 5.0) -> None:
    """Ask actors to close their sessions (a dead or hung actor is skipped)."""
    try:
        ray.get([a.close.remote() for a in actors], timeout=timeout_s)
    except Exception:  # dead, restarting or hung: killing it next is enough
        pass


def wait_until_ready(pool: EvaluatorPool, timeout_s: float = 60.0) -> None:
    """Block until every actor answers (actor start-up is a few seconds)."""
    deadline = time.monotonic() + timeout_s
    for a in pool.actors:
        try:
            ray.get(a.pid.remote(), timeout=max(0.1, deadline - time.monotonic()))
        except GetTimeoutError:
            raise TimeoutError("evaluator actors did not start") from None


def submit_job(address: str, entrypoint: str, submission_id: str,
               working_dir: str | None = None, env: Mapping[str, str] | None = None) -> str:
    """Submit ``entrypoint`` as a Ray Job to the cluster whose dashboard is ``address``.

    Returns the submission id; a job already submitted under that id is left alone
    (submitting the same experiment again resumes it when that job ends).
    """
    from ray.job_submission import JobSubmissionClient

    try:
        client = JobSubmissionClient(address)
    except Exception as e:  # unreachable, not a dashboard, refused token...
        raise LegbotsError(f"--address {address}: cannot reach a Ray dashboard there "
                           f"({type(e).__name__}: {e})") from None
    runtime_env: dict[str, Any] = {"env_vars": {**LOOPBACK_ENV, **dict(env or {})}}
    if working_dir is not None:
        runtime_env["working_dir"] = working_dir
    try:
        existing = client.get_job_status(submission_id)
    except Exception:  # unknown id: submit it
        existing = None
    if existing is not None and not existing.is_terminal():
        return submission_id
    sid = submission_id if existing is None else f"{submission_id}-{int(time.time())}"
    deadline = time.monotonic() + 90.0
    while True:
        try:
            return str(client.submit_job(entrypoint=entrypoint, submission_id=sid,
                                         runtime_env=runtime_env))
        except RuntimeError as e:  # a fresh cluster's job agent answers "try again later"
            if "try again" not in str(e) or time.monotonic() > deadline:
                raise LegbotsError(f"--address {address}: the job was refused: {e}") from None
            time.sleep(2.0)
