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

import contextlib
import functools
import logging
import math
import os
import secrets
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import ray
from ray._private import node as ray_node
from ray._private import ray_constants
from ray._private import state as ray_state
from ray._private import worker as ray_worker
from ray.exceptions import ActorDiedError, GetTimeoutError, RayActorError, RayTaskError
from ray.util.metrics import Counter, Gauge, Histogram

import services
from legbots_core.errors import LegbotsError
from legbots_core.scores import Status
from services import watchdog
from services.evaluation import EvalRecord, EvalRequest, WorkerContext, evaluate_request
from services.streaming import StreamError, WorkerStream

NAMESPACE = "legbots"
LOOPBACK_ENV = {services.RAY_CLUSTER_ENV: "0", "RAY_USAGE_STATS_ENABLED": "0"}
DEFAULT_DASHBOARD_PORT = 8265
STATS_EVERY_S = 5.0
"""A worker writes its store counters (hits, misses, build time...) to the store at most
this often, after an evaluation, and when it is closed (``legbots store info`` sums them)."""
HANG_ENV = "LEGBOTS_TEST_HANG_CANDIDATE"
"""Test hook: a worker asked to evaluate the candidate this names sleeps instead, for an
hour (how the tests make a real actor hang; the pool passes it on to its workers)."""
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


AUTH_TOKEN_FILE = Path.home() / ".ray" / "auth_token"
"""Where Ray 2.61 keeps the token its dashboard asks for (docs/ecosystem.md §2)."""


def dashboard_line(url: str, token_file: Path = AUTH_TOKEN_FILE) -> str:
    """``Ray dashboard: URL``, with how to get the token when the dashboard asks for one."""
    if not token_file.is_file():
        return f"Ray dashboard: {url}"
    return f"Ray dashboard: {url}  (it asks for a token: paste the contents of {token_file})"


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
    return Runtime(_gcs_address(info), info.dashboard_url or None, False)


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
    try:  # "local": a new cluster, even where Ray's temp dir names a running one (ray start)
        with _lean_head_node():
            info = ray.init(address="local", num_cpus=num_cpus, include_dashboard=dashboard,
                            dashboard_host="127.0.0.1", dashboard_port=dashboard_port,
                            namespace=NAMESPACE, log_to_driver=False, configure_logging=False,
                            _node_ip_address=None if node_ip in services.LOOPBACK_HOSTS
                            else node_ip)
    except BaseException:  # Ctrl-C or a failed start: stop what had started
        if ray.is_initialized():
            ray.shutdown()
        _stop_watchdog(dog)
        raise
    finally:
        for var in session_env:
            os.environ.pop(var, None)
    url = info.dashboard_url or None
    return Runtime(_gcs_address(info), f"http://{url}" if url else None, True, dog)


def _gcs_address(info: Any) -> str:
    """The GCS address of what ``ray.init`` returned (a RayContext; typed as its base)."""
    return str(info.address_info["gcs_address"])


def cluster_cpus() -> int:
    """CPUs of the connected cluster (evaluator actors take one each)."""
    return int(ray.cluster_resources().get("CPU", 1))


def shutdown(rt: Runtime) -> None:
    """Disconnect (and stop an embedded cluster, then whatever of it is left)."""
    if ray.is_initialized():
        if rt.embedded:
            _stop_autoscaler_monitor()
        ray.shutdown()
    if rt.watchdog is not None:
        _stop_watchdog(rt.watchdog)


def _stop_autoscaler_monitor(timeout_s: float = 5.0) -> None:
    """Kill the embedded cluster's autoscaler monitor before ``ray.shutdown`` stops the rest.

    ``ray.shutdown`` stops the processes ``ray.init`` started one after another, each given
    a SIGTERM and up to 1 s before a SIGKILL, the GCS before the monitor. The monitor
    answers SIGTERM by reporting its own death to the GCS, which is gone by then, so it
    always used its whole second: 1.0 of the 1.3-1.6 s a shutdown took (docs/sim-speed.md,
    End to end). Nothing of a local cluster that is being torn down needs that report or
    anything else of the monitor, so it gets the SIGKILL at once; ``ray.shutdown`` then
    finds it ended and goes on. A Ray without the process table (an internal of
    ``ray.init``'s node) keeps its own order.
    """
    node = getattr(ray_worker, "_global_node", None)
    table = getattr(node, "all_processes", None)
    if not isinstance(table, dict):
        return
    for info in table.get(ray_constants.PROCESS_TYPE_MONITOR, ()):
        proc = getattr(info, "process", None)
        if proc is None or proc.poll() is not None:
            continue
        proc.kill()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:  # ray.shutdown waits for it again
            pass


DASHBOARD_SPAWN_WAIT_S = 2.0
"""How long a failed or interrupted embedded start waits for the dashboard's thread (which
spawns the dashboard first, then waits up to Ray's dashboard timeout, 60 s, for it to
register); a dashboard left behind ends with that thread (``PR_SET_PDEATHSIG``) or with
the watchdog."""


@contextlib.contextmanager
def _lean_head_node() -> Iterator[None]:
    """While ``ray.init`` starts the embedded cluster's head node: no log monitor, the
    dashboard starting beside the raylet instead of before it, and a free port for the
    dashboard agent when its fixed one is taken.

    - *The log monitor* tails every log file of the node twice a second and publishes new
      lines to the GCS for drivers that print their workers' output. The embedded
      cluster's only driver starts with ``log_to_driver=False``, and the dashboard's log
      view, ``ray logs`` and Ray's state API read the log files themselves (through the
      dashboard agent). It cost about 1 % of a core for as long as a run lasted, and half a
      core second to start (docs/sim-speed.md, End to end). ``ray start`` and Ray's test
      clusters can leave it out (``include_log_monitor``); ``ray.init`` has no switch, so
      the head node's parameters get it here.
    - *The dashboard.* Ray starts the dashboard's head and waits until it has registered
      its address (about 2 s of Python imports on 2 cores), and only then starts the raylet
      and waits for that to register (another 2 s, its agents' imports). Nothing the raylet
      starts needs the dashboard's address (a worker builds it from its own parameters), so
      the dashboard starts in a thread here and ``ray.init`` waits for both at once:
      ``ray.init`` took 3.6-4.3 s instead of 4.2-5.4 (docs/sim-speed.md). A dashboard that
      fails to start still fails ``ray.init``, after the raylet. The thread then waits for
      the dashboard's process: Ray asks the kernel to kill each process it starts when the
      thread that started it ends (``PR_SET_PDEATHSIG``).
    - *The dashboard agent's HTTP port*, which serves Ray Jobs and the dashboard's log
      view, is a fixed 52365 that ``ray.init`` cannot move: a second embedded run on the
      machine found it taken and went without both. The head node's parameters ask for
      port 0 instead when 52365 is taken: the agent binds a free one and reports it, and
      the dashboard finds the agent through the GCS, whatever its port.

    All three are internals of ``ray.init``'s node (``ray._private.node.Node``); a Ray without
    them starts as it would without this.
    """
    node_cls = getattr(ray_node, "Node", None)
    init = getattr(node_cls, "__init__", None)
    start_api = getattr(node_cls, "start_api_server", None)
    if node_cls is None or init is None or start_api is None:
        yield
        return
    started: list[threading.Event] = []
    failed: list[BaseException] = []

    def api_beside(node: Any, *args: Any, **kwargs: Any) -> None:
        ready = threading.Event()

        def run() -> None:
            try:
                start_api(node, *args, **kwargs)
            except BaseException as e:  # raised in ray.init's thread, after the raylet
                failed.append(e)
                return
            finally:
                ready.set()
            # Ray starts its processes with PR_SET_PDEATHSIG, which fires when the *thread*
            # that started one ends: this one lives as long as the dashboard does.
            for info in node.all_processes.get(ray_constants.PROCESS_TYPE_DASHBOARD, ()):
                info.process.wait()

        threading.Thread(target=run, name="legbots-ray-dashboard", daemon=True).start()
        started.append(ready)  # once it runs: a thread that did not start sets nothing

    def lean_init(node: Any, ray_params: Any, *args: Any, **kwargs: Any) -> None:
        if not kwargs.get("head"):  # ray.init starts its head node by keyword
            init(node, ray_params, *args, **kwargs)
            return
        if getattr(ray_params, "include_log_monitor", False) is None:
            ray_params.include_log_monitor = False
        agent_port = getattr(ray_params, "dashboard_agent_listen_port", None)
        if agent_port and not port_is_free(agent_port):  # another run's agent holds it
            ray_params.dashboard_agent_listen_port = 0  # the agent binds one and says which
        node.start_api_server = functools.partial(api_beside, node)
        try:
            init(node, ray_params, *args, **kwargs)
        except BaseException:  # Ctrl-C or a failed start: the dashboard spawned long before
            for ready in started:  # (the thread's first step), while the marker was set
                ready.wait(DASHBOARD_SPAWN_WAIT_S)
            raise
        finally:
            del node.start_api_server
        for ready in started:  # the dashboard has registered before ray.init returns
            ready.wait()
        if failed:
            raise failed[0]

    node_cls.__init__ = lean_init
    try:
        yield
    finally:
        node_cls.__init__ = init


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
    """One worker process: one PyBullet client at a time, compiled robots kept by key.

    ``env`` is set in the process's environment before anything reads it (the store's
    root and options, the tests' hang hook): an argument rather than a Ray
    ``runtime_env``, which would make Ray start a dedicated process for the actor and
    leave the workers it prestarted idle (a pool ready 20-33 % sooner, the idle workers'
    start not wasted: see tests/benchmarks/bench_service.py).
    """

    def __init__(self, run_id: str, index: int, stream_endpoint: str | None = None,
                 stream_rates: Mapping[str, float] | None = None, announce: bool = True,
                 env: Mapping[str, str] | None = None) -> None:
        os.environ.update(env or {})
        self.endpoint, self.rates = stream_endpoint, dict(stream_rates or {})
        self.streams: dict[str, WorkerStream | None] = {}  # run -> its live stream
        self.ctx = WorkerContext()
        self.run_id, self.index = run_id, index
        self._stats_at = -math.inf  # monotonic s of the last flush of the store counters
        keys = ("run",)
        self.m_evals = Counter("legbots_evaluations", "Evaluations finished", keys)
        self.m_seconds = Histogram("legbots_evaluation_seconds", "Wall time of one evaluation",
                                   [0.1, 0.25, 0.5, 1, 2, 4, 8, 16, 32], keys)
        self.m_hits = Counter("legbots_robot_cache_hits", "Compiled robots reused", keys)
        self.m_misses = Counter("legbots_robot_cache_misses", "Robots compiled", keys)
        if stream_endpoint is not None and announce:  # the pool's run streams from the start
            self._stream(run_id)

    def _stream(self, run: str) -> WorkerStream | None:
        """The live stream of ``run`` (opened once; None when no hub listens)."""
        if run not in self.streams:
            self.streams[run] = _worker_stream(self.endpoint, run, self.index, self.rates)
        return self.streams[run]

    def evaluate(self, request: EvalRequest, run: str | None = None,
                 stream: bool = True) -> EvalRecord:
        """Run one request of ``run`` (default: the pool's; see services.evaluation),
        publishing its live frames if ``stream`` and the pool streams.

        The record's ``timings_s`` gain the actor's side of the call, for the accounting
        of where a run's wall time goes (tests/benchmarks/timeline.py): ``worker_s`` and
        ``worker_cpu_s`` (wall and process CPU of the whole call: the evaluation, the
        stream's begin and end, metrics, store counters), ``start_unix`` and ``end_unix``
        (its span on the wall clock, comparable across processes) and, when it streamed,
        ``stream_s`` (the frame callback's share of ``sim_s``)."""
        start_unix, t0, cpu0 = time.time(), time.perf_counter(), time.process_time()
        if os.environ.get(HANG_ENV) and request.candidate_id == os.environ[HANG_ENV]:
            time.sleep(3600.0)  # a hung step, for the pool's timeout (tests only)
        run = run or self.run_id
        live = self._stream(run) if stream and self.endpoint is not None else None
        ctx = self.ctx if live is None else live.context
        hits, misses = ctx.hits, ctx.misses
        stream_s = 0.0
        if live is None:
            rec = evaluate_request(request, ctx)
        else:  # the wire format is JSON: the request as a dict, the outcome's summary
            with live.evaluation(request.as_dict()) as frames:
                def timed(f: Callable[..., Any]) -> Callable[..., Any]:
                    def call(*args: Any) -> Any:
                        nonlocal stream_s
                        t = time.perf_counter()
                        try:
                            return f(*args)
                        finally:
                            stream_s += time.perf_counter() - t
                    return call

                # due first (most ticks end there, no poses read), send for the frames due
                rec = evaluate_request(request, ctx, timed(frames.send),
                                       frame_due=timed(frames.due))
                # terms and error too: a watcher says what the robot did, or why it failed
                frames.end({"score": rec.score, "status": rec.status.value,
                            "robot_address": rec.robot_address, "terms": dict(rec.terms),
                            "error": rec.error})
        tags = {"run": run}
        self.m_evals.inc(tags=tags)
        self.m_seconds.observe(rec.timings_s.get("total_s", 0.0), tags=tags)
        if ctx.hits > hits:
            self.m_hits.inc(ctx.hits - hits, tags=tags)
        if ctx.misses > misses:
            self.m_misses.inc(ctx.misses - misses, tags=tags)
        self._flush_stats(ctx)
        timings = {**rec.timings_s, **({"stream_s": stream_s} if live is not None else {}),
                   "worker_s": time.perf_counter() - t0,
                   "worker_cpu_s": time.process_time() - cpu0,
                   "start_unix": start_unix, "end_unix": time.time()}
        return replace(rec, worker=self.index, timings_s=timings)

    def _flush_stats(self, ctx: WorkerContext, force: bool = False) -> None:
        """Write the store counters of ``ctx`` (every STATS_EVERY_S at most, unless
        ``force``)."""
        now = time.monotonic()
        if force or now - self._stats_at >= STATS_EVERY_S:
            self._stats_at = now
            try:
                ctx.cache.store.flush_stats()
            except Exception as e:  # counters are best effort: never fail an evaluation
                logging.getLogger("legbots.actors").warning("store counters not written: %s", e)

    def pid(self) -> int:
        """The worker's process id (the pool's liveness probe; tests kill it)."""
        return os.getpid()

    def close(self) -> None:
        """Write the store counters and close the worker's zenoh sessions (before the actor
        is killed)."""
        self._flush_stats(self.ctx, force=True)
        for live in self.streams.values():
            if live is not None:
                self._flush_stats(live.context, force=True)
                live.close()
        self.streams = {}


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


def _failed(request: EvalRequest, error: str) -> EvalRecord:
    """The record of a request whose worker raised or kept dying (not memoized: retried
    when the run resumes)."""
    return EvalRecord.not_run(request, Status.FAILED, error)


PROBE_FIRST_S = 0.05
"""Delay before the first look at an actor whose call failed, s (then doubled)."""
PROBE_MAX_S = 0.5
"""Longest delay between two looks at an unavailable actor, s."""
PROBE_TIMEOUT_S = 30.0
"""A probe unanswered this long is sent again, s."""
RESTARTING = frozenset({"RESTARTING", "PENDING_CREATION", "DEPENDENCIES_UNREADY"})
"""Actor states in which a call cannot run yet."""
SETTLE_S = 10.0
"""How long a feed that has every record still waits for the probe of a lost call, s: its
worker's death is then recorded with the run that lost it (a generation can end sooner than
a lost node's actor restarts elsewhere, 1-2 s)."""


def _actor_state(actor: Any) -> str | None:
    """The actor's state in the cluster's actor table (``ALIVE``, ``RESTARTING``, ``DEAD``
    ...), or None when it cannot be read.

    A call sent to a restarting actor fails only after about 2 s, even when the actor is
    back sooner (measured on Ray 2.61); the table tells at once. It is read through a
    private Ray API (``ray._private.state``; the public ``ray.util.state`` needs the
    dashboard), so any failure to read it means "unknown": the pool then probes.
    """
    try:
        info = ray_state.actors(actor._actor_id.hex())
    except Exception:  # an API that moved, a GCS hiccup: probe instead
        return None
    return str(info["State"]) if isinstance(info, Mapping) and "State" in info else None


@dataclass(frozen=True)
class Job:
    """One evaluation for the pool: the request, the run it is for, whether to stream it.

    Attributes:
        tag: the run's id (metrics, live frames and worker events are the run's).
        request: what to evaluate.
        stream: publish its live frames (when the pool has a stream endpoint).
        timeout_s: the wall time it may take, s (None: the pool's ``timeout_s``).
    """

    tag: str
    request: EvalRequest
    stream: bool = True
    timeout_s: float | None = None

    @property
    def key(self) -> tuple[str, str]:
        """(run, candidate id): unique in a pool that serves several runs."""
        return self.tag, self.request.candidate_id


class Feed(Protocol):
    """Where :meth:`EvaluatorPool.serve` takes its jobs and delivers their records.

    The pool calls ``take`` whenever an actor is free, ``give_back`` with a job whose call
    was lost (to be taken again, behind the others), ``done`` once with each job's record,
    ``event`` with each worker event (``run`` is the run of the job concerned, or of the
    job the actor ran last; None when it ran none), and stops when ``finished``.
    """

    def take(self) -> Job | None: ...

    def give_back(self, job: Job) -> None: ...

    def done(self, job: Job, rec: EvalRecord) -> None: ...

    def event(self, run: str | None, ev: dict[str, Any]) -> None: ...

    def finished(self) -> bool: ...


class ListFeed:
    """The jobs of one list of requests of one run (:meth:`EvaluatorPool.run`).

    Attributes:
        out: the records by candidate id.
    """

    def __init__(self, tag: str, requests: Iterable[EvalRequest],
                 on_result: Callable[[EvalRecord], None] | None = None,
                 on_event: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.queue = deque(Job(tag, r) for r in {r.candidate_id: r for r in requests}.values())
        self.wanted = len(self.queue)
        self.on_result, self.on_event = on_result, on_event
        self.out: dict[str, EvalRecord] = {}

    def take(self) -> Job | None:
        """The next request in order."""
        return self.queue.popleft() if self.queue else None

    def give_back(self, job: Job) -> None:
        """Behind the others."""
        self.queue.append(job)

    def done(self, job: Job, rec: EvalRecord) -> None:
        """Keep the record and pass it on."""
        self.out[job.request.candidate_id] = rec
        if self.on_result is not None:
            self.on_result(rec)

    def event(self, run: str | None, ev: dict[str, Any]) -> None:
        """Pass it on (every event of the pool is the run's)."""
        if self.on_event is not None:
            self.on_event(ev)

    def finished(self) -> bool:
        """Every request has its record."""
        return len(self.out) >= self.wanted


Finish = Callable[[int | None, Job, EvalRecord], None]
Emit = Callable[[Job | None, dict[str, Any]], None]


@dataclass
class _Slot:
    """What the pool knows of one actor between calls (loop bookkeeping, not a value).

    Attributes:
        pid: process id of the actor's last answer (None: not answered yet).
        call: (pid ref, evaluate ref, job) in flight; the pid call runs first, so
            when it answered, the process that answered took the request.
        started: monotonic s at which the call's ``pid()`` answered (the evaluation
            began then; its time limit counts from there), None before.
        down_since: monotonic s since a call failed; None while the actor is usable.
        taken: (job, pid) that was running when the call failed, or None.
        probe: the pid ref sent to find out whether the actor is back.
        probe_sent: monotonic s at which it was sent.
        probe_at: monotonic s at which to send the next probe.
        backoff_s: the delay before the probe after the next failed one.
        respawns: replacements since the actor last answered (an actor that cannot start).
    """

    pid: int | None = None
    call: tuple[Any, Any, Job] | None = None
    started: float | None = None
    down_since: float | None = None
    taken: tuple[Job, int] | None = None
    tag: Job | None = None  # the last job dispatched (whose run hears of a restart)
    probe: Any = None
    probe_sent: float = 0.0
    probe_at: float = 0.0
    backoff_s: float = PROBE_FIRST_S
    respawns: int = 0


class EvaluatorPool:
    """A fixed number of named evaluator actors and a dispatcher over them.

    An actor whose call fails (``RayActorError``: its process died, or the call
    reached it while Ray restarts it) gets no work until the actor table says it is
    back (read with back-off) and it answers a probe (``pid()``); its request goes to
    the back of the queue, for whichever actor is alive and free first (so a burst
    of kills spreads over candidates). The probe's answer tells what
    happened: a new process id means the process that ran the request died (a
    death, counted against the candidate); the same one means a call error only,
    which costs the candidate nothing. Each dispatch is a ``pid()`` call followed
    by ``evaluate()``: a call that fails after its ``pid()`` answered was running
    on the process that died. A candidate whose worker died ``max_attempts`` times
    is recorded as failed (a candidate that crashes its worker every time cannot
    stall the run); the default, 12, outlasts a burst of kills that all land on one
    candidate (at the end of a generation only one may be running: the burst test's 8
    kills in 10 s then hit it each time). An evaluation still running
    ``timeout_s`` after it began (its ``pid()`` answered) is not waited for: its actor
    is killed and replaced by a fresh process and the candidate is recorded with
    status ``timeout`` (not retried: it would hang again), so one hung step cannot
    stall the run. Deaths, restarts, retries and timeouts are reported to ``on_event``.

    Args:
        run_id: names the actors ``<run_id>-eval-<k>`` in the legbots namespace.
        workers: number of actors (one CPU each).
        recycle_after: replace an actor by a fresh process after this many evaluations.
        max_attempts: a request whose worker died this many times is recorded as failed.
        timeout_s: wall time one evaluation may take, s (None: no limit).
        stream_endpoint: zenoh hub the workers publish live states to (None: no streaming).
        stream_rates: ``rate_hz`` and ``max_wall_hz`` of the workers' frames (the
            experiment's ``[streaming]``; missing: the defaults).
        store_root: the artifact store the workers compile parts through (their
            ``LEGBOTS_STORE``; None: the workers' default).
        shared: the pool serves several runs (:meth:`serve`; ``run_id`` then names the
            pool only): a worker opens a run's live stream at its first evaluation of it.

    Attributes:
        lost: calls that failed and were dispatched again.
        deaths: worker processes found dead (with or without a request).
    """

    def __init__(self, run_id: str, workers: int, recycle_after: int = 500,
                 max_attempts: int = 12, stream_endpoint: str | None = None,
                 store_root: str | None = None,
                 stream_rates: Mapping[str, float] | None = None,
                 timeout_s: float | None = None, shared: bool = False) -> None:
        self.shared = shared
        if timeout_s is not None and not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.run_id, self.recycle_after, self.max_attempts = run_id, recycle_after, max_attempts
        self.timeout_s = timeout_s
        self.stream_endpoint = stream_endpoint
        self.stream_rates = dict(stream_rates or {})
        # small BLAS calls: threads only contend (numpy's pool is already one thread by
        # then, services.evaluation.single_blas_thread; this is for the processes it starts)
        env = {"OPENBLAS_NUM_THREADS": "1"}
        if store_root is not None:
            env["LEGBOTS_STORE"] = str(store_root)
        for var in ("LEGBOTS_STORE_OPTIONS", HANG_ENV):  # an object store's credentials, a test
            if os.environ.get(var):
                env[var] = os.environ[var]
        self.worker_env = env  # each actor's environment (see Evaluator)
        self.actors = [self._spawn(k) for k in range(workers)]
        self.slots = [_Slot() for _ in range(workers)]
        self.done_by = [0] * workers
        self.lost = self.deaths = 0
        self._deaths: dict[tuple[str, str], int] = {}  # job -> deaths of the worker running it
        self._errors: dict[tuple[str, str], int] = {}  # job -> failed calls without a death
        self._sent: dict[tuple[str, str], int] = {}  # job -> dispatches
        self.best = Gauge("legbots_best_score", "Best score so far", ("run",))
        self.best.set_default_tags({"run": run_id})
        self.evals_total = Counter("legbots_coordinator_evaluations",
                                   "Evaluations collected by the coordinator", ("run",))

    def _spawn(self, k: int) -> Any:
        name = f"{self.run_id}-eval-{k}"
        try:  # a leftover from a killed coordinator: replace it
            ray.kill(ray.get_actor(name, namespace=NAMESPACE), no_restart=True)
        except ValueError:
            pass
        remote: Any = Evaluator  # an actor class: ray.remote's typing does not say so
        return remote.options(name=name, namespace=NAMESPACE).remote(
            self.run_id, k, self.stream_endpoint, self.stream_rates, not self.shared,
            self.worker_env)

    def pids(self) -> list[int]:
        """Process ids of the actors."""
        return list(ray.get([a.pid.remote() for a in self.actors]))

    def run(self, requests: Iterable[EvalRequest],
            on_result: Callable[[EvalRecord], None] | None = None,
            on_event: Callable[[dict[str, Any]], None] | None = None
            ) -> dict[str, EvalRecord]:
        """Evaluate every request; results by candidate id, each exactly once.

        Results are collected as they complete (any order). ``on_event`` receives
        the pool's worker events, JSON-native dicts with ``event`` and ``worker``
        (the actor's index): ``died`` (``pid`` of the dead process; ``candidate_id``
        and ``attempt``, its deaths so far, when it was running one), ``restarted``
        (the new ``pid``, ``down_s`` unavailable), ``unavailable`` (a call failed but
        the process lived: ``pid``, ``candidate_id``), ``retry`` (``candidate_id``
        dispatched again to ``worker``: ``attempt``, its dispatches so far, and
        ``deaths``) and ``timeout`` (``candidate_id`` ran ``after_s`` on process ``pid``,
        more than ``timeout_s``: the actor was killed and replaced).
        """
        feed = ListFeed(self.run_id, requests, on_result, on_event)
        self.serve(feed)
        return feed.out

    def serve(self, feed: Feed) -> None:
        """Evaluate what ``feed`` gives until it says it is finished (see :class:`Feed`):
        each job exactly once, dispatched to whichever actor is free, as :meth:`run`
        describes (a lost call goes back to the feed, behind the others). With every
        record in, it still waits, up to :data:`SETTLE_S`, for the probe of a call lost
        during this call, so that its worker's death is recorded with the run that lost it."""
        done: set[tuple[str, str]] = set()

        def finish(k: int | None, job: Job, rec: EvalRecord) -> None:
            if job.key in done:
                return
            done.add(job.key)
            for counts in (self._sent, self._deaths, self._errors):
                counts.pop(job.key, None)
            self.evals_total.inc(tags={"run": job.tag})
            if k is not None:
                self.done_by[k] += 1
            feed.done(job, rec)

        def emit(job: Job | None, ev: dict[str, Any]) -> None:
            feed.event(None if job is None else job.tag, ev)

        def refill(k: int) -> None:
            """Give the free, live actor ``k`` the next job waiting, if there is one."""
            job = feed.take()
            while job is not None and job.key in done:
                job = feed.take()  # recorded failed while it waited
            if job is not None:
                self._dispatch(k, job, emit)

        settle_by: float | None = None
        began = time.monotonic()
        while True:
            now = time.monotonic()
            if feed.finished():  # done, unless a lost call's process is not yet known dead
                if not self._undecided(began):
                    break
                settle_by = now + SETTLE_S if settle_by is None else settle_by
                if now >= settle_by:
                    break
            for k, s in enumerate(self.slots):
                if s.down_since is None and s.call is None:
                    refill(k)
                elif s.down_since is not None and s.probe is None and now >= s.probe_at:
                    if _actor_state(self.actors[k]) in RESTARTING:  # not back yet: look later
                        s.backoff_s = min(2 * s.backoff_s, PROBE_MAX_S)
                        s.probe_at = now + s.backoff_s
                    else:
                        s.probe, s.probe_sent = self.actors[k].pid.remote(), now
            if not any(s.respawns <= self.max_attempts for s in self.slots):
                while (job := feed.take()) is not None:  # every actor fails to start
                    finish(None, job, _failed(job.request, "no evaluator could start"))
                if not any(s.call for s in self.slots):
                    break
            waiting = {s.call[1]: (k, "call") for k, s in enumerate(self.slots) if s.call}
            waiting.update({s.probe: (k, "probe") for k, s in enumerate(self.slots)
                            if s.probe is not None})
            due = [s.probe_at if s.probe is None else s.probe_sent + PROBE_TIMEOUT_S
                   for s in self.slots if s.down_since is not None]
            # when each evaluation with a time limit began, and its deadline
            waiting.update({s.call[0]: (k, "started") for k, s in enumerate(self.slots)
                            if s.call and s.started is None
                            and self._limit(s.call[2]) is not None})
            due += [s.started + limit for s in self.slots
                    if s.call and s.started is not None
                    and (limit := self._limit(s.call[2])) is not None]
            if settle_by is not None:
                due.append(settle_by)
            timeout = max(0.0, min(due) - now) if due else None
            if not waiting:  # every actor waits for its next probe
                if timeout is None:  # nothing queued, nothing in flight: the feed is done
                    break
                time.sleep(timeout)
                continue
            refs = list(waiting)
            ready, rest = ray.wait(refs, num_returns=1, timeout=timeout)
            if ready and rest:  # and whatever else is ready too: one pass over the slots
                more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
                ready += more
            for ref in ready:
                k, kind = waiting[ref]
                if kind == "call":
                    self._collected(k, feed, finish, refill)
                elif kind == "started":
                    slot = self.slots[k]
                    if slot.call is not None and slot.call[0] == ref:  # not a job refilled since
                        slot.started = time.monotonic()
                else:
                    self._probed(k, finish, emit)
            for k, s in enumerate(self.slots):
                if s.call and s.started is not None \
                        and (limit := self._limit(s.call[2])) is not None \
                        and time.monotonic() - s.started > limit:
                    self._timed_out(k, finish, emit)
            for s in self.slots:  # a probe lost on the way: send another
                if s.probe is not None and time.monotonic() - s.probe_sent > PROBE_TIMEOUT_S:
                    s.probe, s.probe_at = None, time.monotonic()
        self._recycle()

    def _undecided(self, since: float) -> bool:
        """A call was lost (at ``since`` or later) and no probe has told yet whether its
        actor's process died (a death is recorded, and counted against the request it ran,
        only then). Older ones are not waited for again: their settling time has passed."""
        return any(s.down_since is not None and s.down_since >= since for s in self.slots)

    def _limit(self, job: Job) -> float | None:
        """The wall time ``job`` may take, s: its own, else the pool's (None: no limit)."""
        return self.timeout_s if job.timeout_s is None else job.timeout_s

    def _dispatch(self, k: int, job: Job, emit: Emit) -> None:
        """Send ``job`` to actor ``k``, after a ``pid()`` that tells which process took it."""
        a, cid = self.actors[k], job.request.candidate_id
        self.slots[k].call = (a.pid.remote(), a.evaluate.remote(job.request, job.tag,
                                                                job.stream), job)
        self.slots[k].started = None
        self.slots[k].tag = job
        self._sent[job.key] = n = self._sent.get(job.key, 0) + 1
        if n > 1:
            emit(job, {"event": "retry", "worker": k, "candidate_id": cid, "attempt": n,
                       "deaths": self._deaths.get(job.key, 0)})

    def _timed_out(self, k: int, finish: Finish, emit: Emit) -> None:
        """The evaluation on actor ``k`` passed its time limit: kill the actor (the process
        may be stuck in native code, beyond any signal Python would see), start a fresh
        one in its place and record the candidate ``timeout``."""
        s = self.slots[k]
        assert s.call is not None and s.started is not None
        pid_ref, _, job = s.call
        req = job.request
        after_s = time.monotonic() - s.started
        try:
            pid: int | None = int(ray.get(pid_ref, timeout=0))
        except Exception:  # the pid answered (that started the clock), or it was an error
            pid = None
        emit(job, {"event": "timeout", "worker": k, "pid": pid,
                   "candidate_id": req.candidate_id, "after_s": round(after_s, 3)})
        try:
            ray.kill(self.actors[k], no_restart=True)
        except Exception:  # already gone
            pass
        self.actors[k] = self._spawn(k)
        self.slots[k] = _Slot()
        self.done_by[k] = 0
        rec = EvalRecord.not_run(req, Status.TIMEOUT, f"the evaluation took more than "
                                 f"{self._limit(job):g} s (budget.evaluation_timeout_s): its "
                                 "worker was replaced", {"total_s": after_s})
        finish(None, job, replace(rec, worker=k))

    def _collected(self, k: int, feed: Feed, finish: Finish,
                   refill: Callable[[int], None]) -> None:
        """The call in flight on actor ``k`` ended: a record, or the actor is down.

        With a record, the actor gets its next waiting job (``refill``) before the record
        goes to the feed: the feed writes it down (an fsynced ledger line, the progress
        display, the live stream), and a generation's last record is told and the next
        generation asked there, so the actor does not wait for either mid-generation."""
        s = self.slots[k]
        assert s.call is not None
        pid_ref, ref, job = s.call
        s.call = None
        try:
            rec = ray.get(ref)
        except RayActorError:
            self.lost += 1
            try:  # answered: the process that answered took the request
                taken: int | None = int(ray.get(pid_ref))
            except RayActorError:  # down before it took it: not this request's death
                taken = None
            s.down_since, s.probe, s.backoff_s = time.monotonic(), None, PROBE_FIRST_S
            s.probe_at = s.down_since + PROBE_FIRST_S
            s.taken = (job, taken) if taken is not None else None
            if taken is not None:
                s.pid = taken
            # Behind the others (a burst of kills then spreads over candidates instead of
            # hitting the retried one again and again), for whichever actor is free first;
            # the death is counted once the probe tells it was one.
            feed.give_back(job)
            return
        except RayTaskError as e:  # a bug in the worker: record, do not crash the run
            rec = _failed(job.request, f"{type(e).__name__}: {e}")
        s.pid = int(ray.get(pid_ref))
        refill(k)
        finish(k, job, rec)

    def _probed(self, k: int, finish: Finish, emit: Emit) -> None:
        """A probe of the unavailable actor ``k`` answered: back (and was it a death?) or not."""
        s = self.slots[k]
        now = time.monotonic()
        try:
            pid: int | None = int(ray.get(s.probe))
        except ActorDiedError:  # gone for good (killed without restart): replace it
            pid = None
        except RayActorError:  # still restarting: probe again later
            s.probe, s.backoff_s = None, min(2 * s.backoff_s, PROBE_MAX_S)
            s.probe_at = now + s.backoff_s
            return
        s.probe = None
        if s.pid is not None and pid != s.pid:
            self._died(k, s.pid, finish, emit)
        elif s.taken is not None:  # the process lived: a call error, not the request's death
            job = s.taken[0]
            cid = job.request.candidate_id
            self._errors[job.key] = n = self._errors.get(job.key, 0) + 1
            emit(job, {"event": "unavailable", "worker": k, "pid": pid, "candidate_id": cid})
            if n >= 4 * self.max_attempts:  # keeps failing on live processes: give up
                finish(None, job, _failed(job.request, f"worker call failed {n} times"))
        s.taken = None
        if pid is None:
            self.actors[k] = self._spawn(k)
            s.pid, s.respawns, s.probe_at = None, s.respawns + 1, now + s.backoff_s
            s.backoff_s = min(2 * s.backoff_s, PROBE_MAX_S)
            return
        if pid != s.pid:
            emit(s.tag, {"event": "restarted", "worker": k, "pid": pid,
                         "down_s": round(now - (s.down_since or now), 3)})
        s.pid, s.down_since, s.respawns = pid, None, 0

    def _died(self, k: int, pid: int, finish: Finish, emit: Emit) -> None:
        """Process ``pid`` of actor ``k`` died: count it against the request it ran."""
        self.deaths += 1
        s = self.slots[k]
        if s.taken is None or s.taken[1] != pid:  # idle, or restarting before it took one
            emit(s.tag, {"event": "died", "worker": k, "pid": pid, "candidate_id": None,
                         "attempt": None})
            return
        job = s.taken[0]
        cid = job.request.candidate_id
        self._deaths[job.key] = n = self._deaths.get(job.key, 0) + 1
        emit(job, {"event": "died", "worker": k, "pid": pid, "candidate_id": cid,
                   "attempt": n})
        if n >= self.max_attempts:
            finish(None, job, _failed(job.request, f"worker died {n} times"))

    def set_best(self, score: float, run: str | None = None) -> None:
        """Publish the best score of ``run`` (default: the pool's) as a Ray metric."""
        self.best.set(score, tags={"run": run or self.run_id})

    def _recycle(self) -> None:
        for k, n in enumerate(self.done_by):
            if n >= self.recycle_after and self.slots[k].call is None:
                _close_actors([self.actors[k]])
                ray.kill(self.actors[k], no_restart=True)
                self.actors[k] = self._spawn(k)
                self.slots[k] = _Slot()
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


JOB_STOP_ENV = {"RAY_JOB_STOP_SIGNAL": "SIGINT", "RAY_JOB_STOP_WAIT_TIME_S": "60"}
"""How `ray job stop` ends a legbots job (read by the job's supervisor, which has the
job's environment): SIGINT, the Ctrl-C that stops every run at a resumable point,
and a minute for it before SIGKILL (Ray's default: SIGTERM, SIGKILL 3 s later; the
ledgers survive that too, only less tidily)."""


@dataclass(frozen=True)
class Submission:
    """A Ray Job of ``legbots submit --address``.

    Attributes:
        submission_id: the job's id.
        running: a job of that id was running already, and was left alone (nothing
            submitted).
        ended: how the job of the requested id had ended (``SUCCEEDED``, ``STOPPED``,
            ``FAILED``) when this one was submitted under a new id; None otherwise.
    """

    submission_id: str
    running: bool = False
    ended: str | None = None


def _job_client(address: str) -> Any:
    from ray.job_submission import JobSubmissionClient

    try:
        return JobSubmissionClient(address)
    except Exception as e:  # unreachable, not a dashboard, refused token...
        raise LegbotsError(f"--address {address}: cannot reach a Ray dashboard there "
                           f"({type(e).__name__}: {e})") from None


def submit_job(address: str, entrypoint: str, submission_id: str,
               working_dir: str | None = None,
               env: Mapping[str, str] | None = None) -> Submission:
    """Submit ``entrypoint`` as a Ray Job to the cluster whose dashboard is ``address``.

    A job running under ``submission_id`` is left alone; when it has ended (finished,
    stopped, failed) the new job gets ``<submission_id>-<unix time>`` (Ray keeps ended
    jobs' ids): submitting the same experiment or campaign again resumes its runs from
    their ledgers.
    """
    client = _job_client(address)
    runtime_env: dict[str, Any] = {"env_vars": {**LOOPBACK_ENV, **JOB_STOP_ENV,
                                                **dict(env or {})}}
    if working_dir is not None:
        runtime_env["working_dir"] = working_dir
    try:
        existing = client.get_job_status(submission_id)
    except Exception:  # unknown id: submit it
        existing = None
    if existing is not None and not existing.is_terminal():
        return Submission(submission_id, running=True)
    sid = submission_id if existing is None else f"{submission_id}-{int(time.time())}"
    deadline = time.monotonic() + 90.0
    while True:
        try:
            got = str(client.submit_job(entrypoint=entrypoint, submission_id=sid,
                                        runtime_env=runtime_env))
            return Submission(got, ended=None if existing is None else str(existing.value))
        except RuntimeError as e:  # a fresh cluster's job agent answers "try again later"
            if "try again" not in str(e) or time.monotonic() > deadline:
                raise LegbotsError(f"--address {address}: the job was refused: {e}") from None
            time.sleep(2.0)


def follow_job(address: str, submission_id: str, on_line: Callable[[str], None]) -> str:
    """Give each line of the job's log to ``on_line`` as it comes, until the job ends;
    its final status (``SUCCEEDED``, ``STOPPED``, ``FAILED``).

    A KeyboardInterrupt leaves the job running: only this client stops following.

    Raises:
        LegbotsError: the log could not be read to its end (the job is not stopped).
    """
    import asyncio

    client = _job_client(address)

    async def tail() -> None:
        pending = ""
        async for chunk in client.tail_job_logs(submission_id):
            *lines, pending = (pending + chunk).split("\n")
            for line in lines:
                on_line(line)
        if pending:
            on_line(pending)

    try:
        asyncio.run(tail())
    except Exception as e:  # the dashboard went away, the connection dropped...
        raise LegbotsError(f"--address {address}: lost the log of Ray job {submission_id} "
                           f"({type(e).__name__}: {e}); the job itself is not stopped: "
                           f"RAY_ADDRESS={address} ray job status {submission_id}") from None
    for _ in range(30):  # the log closes a moment before the status is terminal
        status = client.get_job_status(submission_id)
        if status.is_terminal():
            break
        time.sleep(1.0)
    return str(status.value)
