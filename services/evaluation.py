"""The evaluation a worker runs: a plain request in, a plain record out.

Requests and records are JSON-native dicts, so they cross process and machine
boundaries (Ray, ledgers) without pickling code objects, and their canonical
form gives the memo key: the same rounded morphology, gait, task, settings and
seed always give the same evaluation (DESIGN, Coordinator).

The function is deterministic (a fresh PyBullet world per evaluation) and
never raises for a bad simulation: an exception while compiling or simulating
becomes status ``failed`` with its explicit penalty and the error text.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import time
import traceback
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from components import REGISTRY, corpus
from legbots_core import __version__
from legbots_core.robot import CompiledRobot, RobotSpec, compile_cached, from_record
from legbots_core.robot.record import LazyMeshes
from legbots_core.scores import PENALTIES, Status
from legbots_core.servo import ServoParams
from legbots_core.sim.episode import FrameCallback, SimSettings, simulate, task
from legbots_core.sim.world import PhysicsSettings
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
            legbots_core.experiment_model.simulation_dict); missing keys take defaults.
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
        """Inverse of :meth:`as_dict`."""
        return EvalRequest(**{f.name: d[f.name] for f in fields(EvalRequest) if f.name in d})

    def memo_key(self) -> str:
        """sha256 of everything that determines the result (not the candidate id)."""
        d = self.as_dict()
        d.pop("candidate_id")
        # As floats (an int 40 and 40.0 are one value); no rounding here: the values are
        # rounded once, to each parameter's own quantum, when the request is made.
        d["robot_values"] = {k: float(v) + 0.0 for k, v in d["robot_values"].items()}
        d["code"] = CODE_VERSION
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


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


class WorkerContext:
    """What a worker keeps between evaluations: loaded robot files, compiled robots.

    Args:
        store_root: the artifact store compiled robots and parts go through (None: ``LEGBOTS_STORE``
            or the default root).
        max_robots: compiled robots kept in memory (least recently used dropped).
    """

    def __init__(self, store_root: str | None = None, max_robots: int = 32) -> None:
        self.cache = StoreCache(open_store(store_root))
        self._specs: dict[str, RobotSpec] = {}
        self._robots: OrderedDict[str, tuple[str, CompiledRobot]] = OrderedDict()
        self.max_robots = max_robots
        self.hits = 0
        self.misses = 0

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
            return hit[1], hit[0], True
        self.misses += 1
        address, compiled = compile_cached(spec, REGISTRY, self.cache, resolved)
        self._robots[mkey] = (address, compiled)
        while len(self._robots) > self.max_robots:
            self._robots.popitem(last=False)
        return compiled, address, False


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
    """SimSettings from a ``[simulation]`` table (flat physics and control keys, ``servo``)."""
    phys = {f.name for f in fields(PhysicsSettings)}
    ctrl = {f.name for f in fields(SimSettings)} - {"physics", "servo"}
    servo = {f.name for f in fields(ServoParams)}
    table = dict(table)
    if table.get("max_start_overlap_mm") is False:  # the table's spelling of "no check"
        table["max_start_overlap_mm"] = None
    return SimSettings(
        physics=PhysicsSettings(**{k: v for k, v in table.items() if k in phys}),
        servo=ServoParams(**{k: v for k, v in dict(table.get("servo", {})).items()
                             if k in servo}),
        **{k: v for k, v in table.items() if k in ctrl})


def evaluate_request(req: EvalRequest, ctx: WorkerContext,
                     on_frame: FrameCallback | None = None) -> dict[str, Any]:
    """Run one request; the record is JSON-native and never an exception.

    Returns:
        candidate_id, score, status, terms, timings_s (compile_s, setup_s, sim_s,
        total_s), robot_address, seed, code_version, pid, memo_key, error (failed only).
    """
    t0 = time.perf_counter()
    record: dict[str, Any] = {"candidate_id": req.candidate_id, "seed": req.seed,
                              "code_version": CODE_VERSION, "pid": os.getpid(),
                              "memo_key": req.memo_key(), "robot_address": None}
    try:
        robot, address, hit = ctx.robot(req.robot, req.robot_values)
        record["robot_address"] = address
        record["robot_cache"] = "hit" if hit else "miss"
        t1 = time.perf_counter()
        settings = sim_settings(req.simulation)
        res = simulate(robot, req.gait_values, task(req.task, req.duration_s), settings,
                       seed=req.seed, on_frame=on_frame)
        record.update(score=res.score, status=res.status.value, terms=dict(res.terms),
                      timings_s={"compile_s": t1 - t0, **res.timings})
    except Exception as e:  # a failure is a value (STYLE rule 5)
        record.update(score=PENALTIES[Status.FAILED], status=Status.FAILED.value, terms={},
                      timings_s={}, error=f"{type(e).__name__}: {e}",
                      traceback=traceback.format_exc(limit=5))
    record["timings_s"]["total_s"] = time.perf_counter() - t0
    return record
