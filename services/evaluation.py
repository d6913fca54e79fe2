"""The evaluation a worker runs: a typed request in, a typed record out.

:class:`EvalRequest` and :class:`EvalRecord` are frozen values of plain fields: they
travel through Ray as they are (no dict in between), and JSON appears only where a
record is written down (:meth:`EvalRecord.ledger_fields`, the ledger) and read back
(:meth:`EvalRecord.from_ledger`, ledgers of any age). The request's canonical form
gives the memo key: the same rounded morphology, gait, task, settings and seed
always give the same evaluation (DESIGN, Coordinator).

The function is deterministic (a fresh PyBullet world per evaluation) and
never raises for a bad simulation: an exception while compiling or simulating
becomes status ``failed`` with its explicit penalty and the error text.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import os
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from components import REGISTRY, corpus
from legbots_core import __version__
from legbots_core.errors import LegbotsError
from legbots_core.experiment.parse import parse_simulation
from legbots_core.geometry import mesh
from legbots_core.robot import CompiledRobot, RobotSpec, compile_cached, from_record
from legbots_core.robot.record import LazyMeshes
from legbots_core.scores import Status, penalty
from legbots_core.sim.episode import (
    FrameCallback,
    FrameGate,
    Recording,
    SimSettings,
    simulate,
    task,
)
from legbots_core.sources import tree_digest
from store.address import is_address
from store.artifacts import open_store
from store.cache import StoreCache
from store.parts import get_robot


def single_blas_thread() -> bool:
    """Run numpy's OpenBLAS on one thread, as in Ray workers (which start with one).

    Matrix products summed over several threads differ in the last bits, and the
    simulation amplifies that: a replay must use the workers' thread count to give
    bit-identical terms. Returns False when numpy's OpenBLAS is not found.
    """
    libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for lib in sorted(libs.glob("libscipy_openblas*.so*")):
        dll = ctypes.CDLL(str(lib))
        for fn in ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads"):
            if hasattr(dll, fn):
                getattr(dll, fn)(1)
                return True
    return False


single_blas_thread()  # every process that evaluates: the CLI, the coordinator, the workers
# And one CSG thread: an evaluator holds one of Ray's CPUs, and manifold3d would start a
# thread per CPU of the node, busy for little gain (legbots_core/geometry/mesh.py).
mesh.start_threads(1)

PACKAGES = ("legbots_core", "components", "store", "services")


_REPO = Path(__file__).resolve().parent.parent
CODE_VERSION = f"{__version__}+{tree_digest(_REPO, PACKAGES, ('.py', '.toml'))[:12]}"
"""The package version and a digest of the sources that ran the evaluation."""


@dataclass(frozen=True)
class EvalRequest:
    """One evaluation to run (JSON-native fields only).

    Attributes:
        candidate_id: the strategy's id for the candidate.
        robot: corpus id or robot file path.
        robot_values: morphology parameters, rounded to their quanta by whoever makes
            the request (``SearchSpace.decode``; a ledger's values already are).
        gait_values: controller parameters.
        task: task name (legbots_core.sim.episode.TASKS).
        duration_s: episode length, s (None: the task's).
        simulation: the ``[simulation]`` table of the experiment (see
            legbots_core.experiment.model.simulation_dict); missing keys take defaults.
        seed: the evaluation's seed.
    """

    candidate_id: str
    robot: str
    robot_values: Mapping[str, float]
    gait_values: Mapping[str, float]
    task: str = "walk"
    duration_s: float | None = None
    simulation: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 1

    def as_dict(self) -> dict[str, Any]:
        """JSON-native form."""
        return {f.name: (dict(v) if isinstance(v := getattr(self, f.name), Mapping) else v)
                for f in fields(self)}

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> EvalRequest:
        """Inverse of :meth:`as_dict`: strict (a key it does not know is not dropped).

        Raises:
            LegbotsError: an unknown or a missing key, named.
        """
        known = [f.name for f in fields(EvalRequest)]
        unknown = sorted(k for k in d if k not in known)
        required = [f.name for f in fields(EvalRequest)
                    if f.default is MISSING and f.default_factory is MISSING]
        missing = [k for k in required if k not in d]
        if unknown or missing:
            what = "; ".join([*(f"unknown key {k!r}" for k in unknown),
                              *(f"missing key {k!r}" for k in missing)])
            raise LegbotsError(f"evaluation request: {what} (keys: {', '.join(known)})")
        return EvalRequest(**{k: d[k] for k in known if k in d})

    def memo_key(self) -> str:
        """sha256 of everything that determines the result (not the candidate id)."""
        d = self.as_dict()
        d.pop("candidate_id")
        # As floats (an int 40 and 40.0 are one value); no rounding here: the values are
        # rounded once, to each parameter's own quantum, when the request is made.
        d["robot_values"] = {k: float(v) + 0.0 for k, v in d["robot_values"].items()}
        d["code"] = CODE_VERSION
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class EvalRecord:
    """The outcome of one evaluation: what a worker returns and the ledger keeps.

    Attributes:
        candidate_id: the request's candidate.
        score: the score (minimized), or the status's penalty; NaN when a ledger held
            null (it is then told as ``failed``).
        status: ok, unstable, infeasible, timeout or failed.
        terms: every score term by name.
        timings_s: compile_s, setup_s, sim_s, total_s (those that were measured).
        robot_address: the robot record it ran, or None (it never got that far).
        seed: the evaluation's seed.
        code_version: the code that ran it.
        memo_key: the request's memo key; None for an outcome that is not the
            evaluation's (a worker that kept dying, a timeout: tried again on resume).
        worker: index of the actor that returned it, or None.
        error: what went wrong (not ok, not simulated), or None.
        traceback: the last frames of the exception, for ``failed`` (not in the ledger).
        robot_cache: ``hit`` or ``miss`` of the worker's compiled robots, or None.
        pid: the worker's process id, or None.
        recording: the trajectory, when the evaluation was asked to record it
            (:func:`evaluate_request` with ``record``; never in the ledger).
    """

    candidate_id: str
    score: float
    status: Status
    terms: Mapping[str, float] = field(default_factory=dict)
    timings_s: Mapping[str, float] = field(default_factory=dict)
    robot_address: str | None = None
    seed: int | None = None
    code_version: str = CODE_VERSION
    memo_key: str | None = None
    worker: int | None = None
    error: str | None = None
    traceback: str | None = None
    robot_cache: str | None = None
    pid: int | None = None
    recording: Recording | None = field(default=None, compare=False, repr=False)

    @staticmethod
    def not_run(req: EvalRequest, status: Status, error: str,
                timings_s: Mapping[str, float] | None = None) -> EvalRecord:
        """The record of a request that produced no evaluation of its own (its worker
        raised, kept dying or ran out of time): the status's penalty, no memo key."""
        return EvalRecord(req.candidate_id, penalty(status), status, {}, dict(timings_s or {}),
                          seed=req.seed, error=error)

    def ledger_fields(self, generation: int, params: Mapping[str, Any]) -> dict[str, Any]:
        """The ``evaluation`` record of the ledger (JSON-native; its field set is the
        ledger format's, unchanged)."""
        return {"candidate_id": self.candidate_id, "generation": generation,
                "params": dict(params), "score": self.score, "terms": dict(self.terms),
                "scores": {"score": self.score, **self.terms}, "status": self.status.value,
                "timings_s": dict(self.timings_s), "robot_address": self.robot_address,
                "seed": self.seed, "code_version": self.code_version,
                "memo_key": self.memo_key, "worker": self.worker, "error": self.error}

    @staticmethod
    def from_ledger(rec: Mapping[str, Any]) -> EvalRecord:
        """The record an ``evaluation`` of a ledger holds (ledgers of any age: missing
        fields take their defaults, a null score reads as NaN)."""
        score, status = rec.get("score"), rec.get("status")
        known = {s.value for s in Status}
        return EvalRecord(
            str(rec["candidate_id"]), math.nan if score is None else float(score),
            Status(status) if status in known else Status.FAILED, dict(rec.get("terms") or {}),
            dict(rec.get("timings_s") or {}), rec.get("robot_address"), rec.get("seed"),
            str(rec.get("code_version") or ""), rec.get("memo_key"), rec.get("worker"),
            rec.get("error"))

    @property
    def told(self) -> float:
        """The value the strategy is told: the score, or the ``failed`` penalty when it is
        not finite (a ledger's null; NaN never reaches the strategy)."""
        return self.score if math.isfinite(self.score) else penalty(Status.FAILED)


def ledger_request(problem: Mapping[str, Any], rec: Mapping[str, Any]) -> EvalRequest:
    """The request that produced the ledger evaluation ``rec``.

    Args:
        problem: the run's ``problem`` record (robot, task, duration_s, simulation, seed).
        rec: an evaluation record; its ``params`` are split by the robot's own parameters.
    """
    names = {p.name for p in corpus.load(problem["robot"]).params}
    params = dict(rec.get("params", {}))
    return EvalRequest(rec["candidate_id"], problem["robot"],
                       {k: v for k, v in params.items() if k in names},
                       {k: v for k, v in params.items() if k not in names}, problem["task"],
                       problem["duration_s"], dict(problem["simulation"]),
                       int(rec.get("seed") or problem["seed"]))


PART_BYTES = 64 * 2**20
"""Parts a worker keeps in memory, bytes of their arrays: about 350 of r01's (185 kB
median), several robots' worth."""


class WorkerContext:
    """What a worker keeps between evaluations: loaded robot files, compiled robots.

    Args:
        store_root: the artifact store compiled robots and parts go through (None: ``LEGBOTS_STORE``
            or the default root).
        max_robots: compiled robots kept in memory (least recently used dropped).
        part_bytes: the parts read or built kept in memory, bytes of their arrays
            (:class:`store.parts.PartMemory`): a new robot whose parts this worker has
            seen reads none of them again.
        on_robot: called with every robot :meth:`robot` returns and its address (a live
            stream announces and serves them); None: nothing is called.
    """

    def __init__(self, store_root: str | None = None, max_robots: int = 32,
                 on_robot: Callable[[CompiledRobot, str], None] | None = None,
                 part_bytes: int = PART_BYTES) -> None:
        self.cache = StoreCache(open_store(store_root), part_bytes)
        self._specs: dict[str, RobotSpec] = {}
        self._robots: OrderedDict[str, tuple[str, CompiledRobot]] = OrderedDict()
        self.max_robots = max_robots
        self.hits = 0
        self.misses = 0
        self.on_robot = on_robot

    def robot(self, name: str, values: Mapping[str, float]) -> tuple[CompiledRobot, str, bool]:
        """The compiled robot, the address of its record in the store and whether it
        was a memory hit (a robot compiled once is kept; one compiled elsewhere is
        one record read)."""
        spec = self._specs.get(name)
        if spec is None:
            spec = self._specs[name] = corpus.load(name)
        resolved = spec.resolve(values)
        mkey = json.dumps({"robot": name, "values": resolved}, sort_keys=True)
        hit = self._robots.get(mkey)
        if hit is not None:
            self.hits += 1
            self._robots.move_to_end(mkey)
            return self._returned(hit[1], hit[0], True)
        self.misses += 1
        address, compiled = compile_cached(spec, REGISTRY, self.cache, resolved)
        self._robots[mkey] = (address, compiled)
        while len(self._robots) > self.max_robots:
            self._robots.popitem(last=False)
        return self._returned(compiled, address, False)

    def _returned(self, robot: CompiledRobot, address: str,
                  hit: bool) -> tuple[CompiledRobot, str, bool]:
        """What :meth:`robot` returns, after telling :attr:`on_robot`."""
        if self.on_robot is not None:
            self.on_robot(robot, address)
        return robot, address, hit

    def compiled(self, address: str) -> CompiledRobot | None:
        """The robot whose record is at ``address``: from memory if compiled here, else
        from the store (meshes load from its parts); None if neither has it."""
        return self.held(address) or self.stored(address)

    def held(self, address: str) -> CompiledRobot | None:
        """The robot of ``address`` if this context compiled it and still keeps it."""
        for a, robot in self._robots.values():
            if a == address:
                return robot
        return None

    def stored(self, address: str) -> CompiledRobot | None:
        """The robot of ``address`` rebuilt from its record in the store, or None."""
        if not is_address(address):
            return None
        rec = get_robot(self.cache.store, address)
        if rec is None:
            return None
        return from_record(rec, LazyMeshes(rec.meta["meshes"], self.cache.part))


def sim_settings(table: Mapping[str, Any]) -> SimSettings:
    """SimSettings from a request's ``[simulation]`` table (flat physics and control keys,
    ``servo``), read by the experiment files' own reader
    (:func:`legbots_core.experiment.parse.parse_simulation`): an unknown key or a value
    out of its declared range is an error naming its key path, not dropped.

    Raises:
        ExperimentError: ``request: simulation.KEY: what is wrong``.
    """
    return parse_simulation(table, "request")


def evaluate_request(req: EvalRequest, ctx: WorkerContext,
                     on_frame: FrameCallback | None = None, *,
                     record: bool = False, frame_due: FrameGate | None = None) -> EvalRecord:
    """Run one request; the outcome is a record, never an exception.

    The one evaluation path: the workers of ``submit``, ``legbots evaluate``, ``legbots
    replay`` (and ``analyze``'s re-simulation) and the viewer's replay all run their
    request here, so equal requests give bit-identical records wherever they run.

    Args:
        req: the request.
        ctx: the compiled robots and the store (a robot ``ctx`` already holds is not
            compiled again: a caller that needs the robot first asks ``ctx.robot``).
        on_frame: called at the control rate with (sim time, link poses): streaming,
            pacing to the wall clock, collecting frames. It observes, it never changes
            the result.
        record: keep the trajectory in the record's ``recording``.
        frame_due: asked before each frame; False skips it and the poses it needs
            (a publisher's :meth:`~services.streaming.publish.FramePublisher.due`).

    Returns:
        the record: score, status and terms of the simulation, timings_s (compile_s,
        setup_s, sim_s, total_s), the robot's address, the memo key; a compile or
        simulation error is status ``failed`` with its penalty, ``error`` and
        ``traceback``.
    """
    t0 = time.perf_counter()
    base = EvalRecord(req.candidate_id, penalty(Status.FAILED), Status.FAILED, seed=req.seed,
                      memo_key=req.memo_key(), pid=os.getpid())
    try:
        robot, address, hit = ctx.robot(req.robot, req.robot_values)
        base = replace(base, robot_address=address, robot_cache="hit" if hit else "miss")
        t1 = time.perf_counter()
        settings = sim_settings(req.simulation)
        res = simulate(robot, req.gait_values, task(req.task, req.duration_s), settings,
                       seed=req.seed, on_frame=on_frame, record=record, frame_due=frame_due)
        rec = replace(base, score=res.score, status=res.status, terms=dict(res.terms),
                      timings_s={"compile_s": t1 - t0, **res.timings}, recording=res.recording)
    except Exception as e:  # a failure is a value (STYLE rule 5)
        rec = replace(base, error=f"{type(e).__name__}: {e}",
                      traceback=traceback.format_exc(limit=5))
    return replace(rec, timings_s={**rec.timings_s, "total_s": time.perf_counter() - t0})
