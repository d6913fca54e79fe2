"""Where the wall time of a run through the service goes: helpers of the service benchmarks.

:class:`CpuSampler` reads the CPU time of this process and of every process it started
(Ray's daemons, the evaluator workers, the watchdog), classified by role; :func:`timeline`
splits the worker capacity (workers x wall) of one run from its ledger's evaluation
timings (``start_unix``, ``end_unix``, ``worker_s``, ``stream_s``, ... written by
:class:`services.actors.Evaluator`). The wall time of the evaluations by status (ok,
crawling, unstable, infeasible, ...) is :func:`services.analysis.timing.by_status`, which
``legbots status`` shows too.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Iterable, Mapping
from typing import Any

import services.actors  # noqa: F401  (importing Ray puts its vendored psutil on sys.path)
from services.analysis import timing

psutil: Any = importlib.import_module("psutil")

ROLES: tuple[tuple[str, str], ...] = (
    ("Evaluator", "evaluators"),
    ("gcs_server", "gcs"),
    ("raylet", "raylet"),
    ("dashboard/agent.py", "dashboard agent"),
    ("runtime_env/agent", "runtime env agent"),
    ("dashboard/dashboard.py", "dashboard"),
    ("log_monitor", "log monitor"),
    ("autoscaler/_private/monitor", "autoscaler monitor"),
    ("watchdog", "watchdog"),
    ("ray::", "other ray workers"),
    ("default_worker", "other ray workers"),
)
"""(what its command line holds, role) of the processes a run starts, first match wins."""


VAGUE = frozenset({"other", "other ray workers"})
"""Roles a process may show on the way to its own (a Ray worker before it takes an actor,
a title being rewritten): a process seen in another role keeps it."""


def role_of(cmdline: str) -> str:
    """The role of a process from its command line (``other`` when none matches)."""
    for needle, role in ROLES:
        if needle in cmdline:
            return role
    return "other"


def kept_role(old: str | None, new: str) -> str:
    """The role of a process seen as ``old`` and now as ``new``: a vague sample
    (:data:`VAGUE`) does not undo a definite role (a prestarted Ray worker that became an
    evaluator stays one, whatever its title reads as later)."""
    return old if old is not None and old not in VAGUE and new in VAGUE else new


class CpuSampler:
    """Samples the CPU time (user + system) of this process and its descendants.

    A process's last sample is what it counts (a process that ends loses at most one
    period); the driver is this process. A background thread samples every ``period_s``
    between :meth:`start` and :meth:`stop`; its own cost is in the driver's figure.
    """

    def __init__(self, period_s: float = 0.5) -> None:
        self.period_s = period_s
        self.me = psutil.Process()
        self._seen: dict[tuple[int, float], tuple[str, float]] = {}
        self._base = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._machine0: Any = None
        self._machine1: Any = None

    def _sample(self) -> None:
        procs = [self.me]
        try:
            procs += self.me.children(recursive=True)
        except psutil.Error:
            pass
        for p in procs:
            try:
                with p.oneshot():
                    t = p.cpu_times()
                    key = (p.pid, p.create_time())
                    role = "driver" if p.pid == self.me.pid else role_of(" ".join(p.cmdline()))
            except psutil.Error:  # gone between the listing and the read
                continue
            old = self._seen.get(key)
            self._seen[key] = (kept_role(None if old is None else old[0], role),
                               t.user + t.system)

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()

    def start(self) -> None:
        """Take the baseline and start sampling."""
        t = self.me.cpu_times()
        self._base = t.user + t.system
        self._machine0 = psutil.cpu_times()
        self._thread.start()

    def stop(self) -> None:
        """Take a last sample and stop."""
        self._stop.set()
        self._thread.join()
        self._sample()
        self._machine1 = psutil.cpu_times()

    def by_role(self) -> dict[str, float]:
        """CPU seconds by role since :meth:`start`."""
        out: dict[str, float] = {}
        for role, cpu in self._seen.values():
            out[role] = out.get(role, 0.0) + cpu
        if "driver" in out:
            out["driver"] -= self._base
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def machine_busy_s(self) -> float | None:
        """CPU seconds the whole machine was busy (every process, ours and others')."""
        if self._machine0 is None or self._machine1 is None:
            return None

        def busy(t: Any) -> float:
            return float(sum(t) - t.idle - getattr(t, "iowait", 0.0))

        return busy(self._machine1) - busy(self._machine0)


def _t(rec: Mapping[str, Any], key: str) -> float:
    return float((rec.get("timings_s") or {}).get(key, 0.0))


def timeline(evals: list[dict[str, Any]], t0: float, t1: float, workers: int
             ) -> dict[str, Any]:
    """Split the worker capacity (``workers`` x wall, wall = ``t1`` - ``t0``, unix s) of one
    run by what the workers did.

    ``startup``: from ``t0`` to the first evaluation's start (Ray's and the actors' start,
    the ledger opened, the first ask), ``teardown``: from the last one's end to ``t1``;
    the steady window between them splits into the workers' calls (simulation without
    the frame callback, streaming = the frame callback, compile, world setup, the
    request/record handling of ``evaluate_request``, the actor's own work around it:
    stream begin/end, metrics, counters) and idle time: at the generation barrier (a
    worker done with its part of a generation while the last candidates of it run),
    between generations (both idle: tell, ledger, checkpoint, ask, dispatch) and the
    dispatch gaps between two evaluations of one generation on one worker. Evaluations of
    several runs (their ``run`` field) share the workers: a generation's end is then no
    barrier, and the idle time is all in ``dispatch_gaps``.

    Returns:
        seconds and ``fractions`` of the capacity (they sum to 1), ``steady`` (the
        fractions of the steady window alone), per-generation barrier idle.
    """
    ev = [e for e in evals if "start_unix" in (e.get("timings_s") or {})]
    if not ev:
        return {}
    first = min(_t(e, "start_unix") for e in ev)
    last = max(_t(e, "end_unix") for e in ev)
    window = last - first
    split = timing.worker_split(ev)  # the calls' parts as `legbots status` gives them
    assert split is not None
    done = split["seconds"]
    actor = sum(_t(e, "worker_s") - _t(e, "total_s") for e in ev)
    parts = {k: done[k] for k in ("simulation", "streaming", "compile", "setup")}
    parts |= {"request": done["other"] + done["unsplit"] - actor, "actor": actor}
    busy = split["worker_s"]
    gens: dict[int, list[dict[str, Any]]] = {}
    for e in ev:
        gens.setdefault(int(e.get("generation", 0)), []).append(e)
    barrier, between, per_gen = 0.0, 0.0, []
    order = sorted(gens) if len({e.get("run") for e in ev}) <= 1 else []
    for i, g in enumerate(order):  # several runs share the workers: their idle is not split
        es = gens[g]
        g_start = min(_t(e, "start_unix") for e in es)
        g_end = max(_t(e, "end_unix") for e in es)
        idle = 0.0
        for w in range(workers):
            mine = [_t(e, "end_unix") for e in es if e.get("worker") == w]
            idle += g_end - (max(mine) if mine else g_start)
        barrier += idle
        per_gen.append({"generation": g, "evaluations": len(es), "span_s": g_end - g_start,
                        "barrier_idle_s": idle})
        if i + 1 < len(order):
            nxt = min(_t(e, "start_unix") for e in gens[order[i + 1]])
            between += workers * max(0.0, nxt - g_end)
    idle_total = workers * window - busy
    seconds = {"startup": workers * (first - t0), **parts, "barrier": barrier,
               "between_generations": between,
               "dispatch_gaps": idle_total - barrier - between,
               "teardown": workers * (t1 - last)}
    capacity = workers * (t1 - t0)
    steady_keys = [k for k in seconds if k not in ("startup", "teardown")]
    return {"wall_s": t1 - t0, "startup_s": first - t0, "steady_s": window,
            "teardown_s": t1 - last, "workers": workers, "evaluations": len(ev),
            "worker_cpu_s": sum(_t(e, "worker_cpu_s") for e in ev), "worker_wall_s": busy,
            "seconds": seconds,
            "fractions": {k: v / capacity for k, v in seconds.items()},
            "steady": {k: seconds[k] / (workers * window) for k in steady_keys},
            "steady_evals_per_s_per_core": len(ev) / (workers * window),
            "generations": per_gen}


def list_makespan(durations: Iterable[float], workers: int) -> float:
    """The makespan of handing ``durations`` out, in order, to whichever worker is free
    first (what the pool does with one generation)."""
    free = [0.0] * workers
    for d in durations:
        k = free.index(min(free))
        free[k] += d
    return max(free)


def barrier_floor(evals: list[dict[str, Any]], workers: int) -> dict[str, float]:
    """The generation barrier's idle worker time, core s, as the pool's schedule gives it
    (ask order) and had every duration been known before the generation began (longest
    first), from the evaluations' own worker wall times; the work alone would need none.

    Evaluations of one run only (a shared pool fills a run's barrier with the others').
    """
    gens: dict[int, list[dict[str, Any]]] = {}
    for e in evals:
        gens.setdefault(int(e.get("generation", 0)), []).append(e)
    out = {"ask_order": 0.0, "longest_first": 0.0}
    for es in gens.values():
        d = [_t(e, "worker_s") for e in sorted(es, key=lambda e: str(e.get("candidate_id")))]
        work = sum(d)
        out["ask_order"] += workers * list_makespan(d, workers) - work
        out["longest_first"] += workers * list_makespan(sorted(d, reverse=True), workers) - work
    return out


def fmt_fractions(fr: Mapping[str, float]) -> str:
    """``startup 4.1 %, simulation 80.2 %, ...``."""
    return ", ".join(f"{k} {v:.1%}" for k, v in fr.items())

