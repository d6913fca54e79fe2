"""The experiment as frozen, typed data, its canonical JSON form and its content digest.

An :class:`Experiment` is what one experiment file (or one run of a campaign)
says, every default filled in, so that two files meaning the same thing give equal
values. :func:`to_dict` writes it back in the file's own schema (parsing that dict
gives the same experiment), :func:`canonical_json` is that dict as sorted,
compact JSON, and :func:`digest` is the sha256 of the canonical JSON of the part
that determines the result (:func:`identity`): the run id of a submission derives
from it, so submitting the same experiment twice resumes it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from legbots_core.servo import ServoParams
from legbots_core.sim.episode import SimSettings, Task, task
from legbots_core.sim.world import PhysicsSettings
from legbots_core.strategy.settings import OptimizerName

FORMAT = 1
"""Version of the experiment schema (part of the digest)."""

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Default zenoh endpoint: loopback only (DESIGN, Live states)."""

Range = tuple[float, float]
"""(low, high) of a searched parameter, in its unit."""
Search = tuple[tuple[str, Range | None], ...]
"""Searched parameters sorted by name; None as a range means the full range."""
Fixed = tuple[tuple[str, float], ...]
"""Parameters held at a value, sorted by name."""


@dataclass(frozen=True)
class RobotSection:
    """Which robot, and which of its morphology parameters are searched or fixed.

    Attributes:
        ref: a corpus id (``r01``) or a path to a robot file (relative paths are
            joined to the experiment file's directory when read from a file).
        kind: ``id`` or ``path``.
        search: the searched parameters with optional narrower ranges (in the
            parameter's unit, mm or deg); None searches every parameter not fixed.
            Parameters neither searched nor fixed stay at their defaults.
        fixed: parameters held at a value.
    """

    ref: str
    kind: Literal["id", "path"] = "id"
    search: Search | None = None
    fixed: Fixed = ()


@dataclass(frozen=True)
class TaskSection:
    """The task (legbots_core.sim.episode.TASKS) with its duration and score.

    Attributes:
        name: a name of TASKS (``walk``, ``walk-energy``, ``checkpoints``, ...).
        duration_s: episode length, s.
        score: a score of legbots_core.scores.SCORES of the task's family.
        objectives: names of legbots_core.objectives.OBJECTIVES of the task's family that
            a multi-objective run minimizes instead of the score (a Pareto front); empty:
            the score alone. The score is still computed and stored for every evaluation.
    """

    name: str
    duration_s: float
    score: str
    objectives: tuple[str, ...] = ()

    def task(self) -> Task:
        """The simulation's Task."""
        base = task(self.name, self.duration_s)
        return Task(base.name, self.score, self.duration_s)


@dataclass(frozen=True)
class GaitSection:
    """Controller parameters searched or fixed (legbots_core.gait.gait_space names).

    Attributes:
        search: searched parameters with optional narrower ranges; None searches
            every controller parameter not fixed.
        fixed: parameters held at a value (``freq = 0.5`` for the low-frequency variant).
    """

    search: Search | None = None
    fixed: Fixed = ()


@dataclass(frozen=True)
class OptimizerSection:
    """The optimizer and its settings (defaults: the paper's BIPOP CMA-ES, docs/facts.md
    "Optimization"; docs/optimizers.md for the others).

    Attributes:
        name: ``bipop`` (legbots' BIPOP CMA-ES), ``tpe``, ``optuna-cmaes``, ``nsga2``
            (Optuna's samplers) or ``random``.
        restarts: large-population restarts after the first run.
        bipop: interleave small-population runs (false: IPOP restarts).
        popsize: population of the first run; None is pycma's 4 + ⌊3 ln d⌋.
        sigma0: initial step size in normalized units; None is 1/d.
        tolfun: stop a run when recent f values span less than this.
        tolx: stop a run when every coordinate's spread is below this.
        elitism: ``initial`` (x0 re-injected until beaten) or ``none``.
        x0: ``defaults`` (the parameters' defaults) or ``random`` (uniform from the seed).
    """

    restarts: int = 3
    bipop: bool = True
    popsize: int | None = None
    sigma0: float | None = None
    tolfun: float = 1e-6
    tolx: float = 1e-3
    elitism: Literal["initial", "none"] = "initial"
    x0: Literal["defaults", "random"] = "defaults"
    name: OptimizerName = "bipop"


@dataclass(frozen=True)
class BudgetSection:
    """When to stop (at least one limit is set).

    Attributes:
        max_evaluations: total evaluations over all restarts, or None.
        max_wall_s: wall time of the run, s, or None.
        evaluation_timeout_s: wall time one evaluation may take, s, or None (no limit):
            a worker still evaluating after it is killed and replaced, and the
            candidate scores status ``timeout``. Not a budget of its own.
    """

    max_evaluations: int | None = None
    max_wall_s: float | None = None
    evaluation_timeout_s: float | None = None


@dataclass(frozen=True)
class StreamingSection:
    """Live states over zenoh.

    Attributes:
        enabled: publish progress and frames.
        endpoint: zenoh endpoint (``tcp/127.0.0.1:7447``).
        rate_hz: frames per simulated second (0: every control tick).
        max_wall_hz: at most this many frames per wall second from one worker (0: no
            cap); a simulation faster than real time sends no more than a screen shows.
    """

    enabled: bool = True
    endpoint: str = DEFAULT_ENDPOINT
    rate_hz: float = 30.0
    max_wall_hz: float = 60.0


@dataclass(frozen=True)
class Experiment:
    """One optimization run, fully specified.

    Attributes:
        name: experiment name (letters, digits, ``.``, ``_``, ``-``).
        seed: master seed (≥ 1).
        description: free text.
        robot: robot and morphology search.
        task: task, duration and score.
        gait: controller search.
        simulation: simulation settings.
        optimizer: strategy settings.
        budget: stopping limits.
        workers: evaluator count, or ``auto`` (one per available CPU).
        store_root: artifact store root (a directory or an fsspec URL); None is the default.
        streaming: live streaming.
        source: the file it came from (not part of the identity).
    """

    name: str
    robot: RobotSection
    task: TaskSection
    budget: BudgetSection
    seed: int = 1
    description: str = ""
    gait: GaitSection = field(default_factory=GaitSection)
    simulation: SimSettings = field(default_factory=SimSettings)
    optimizer: OptimizerSection = field(default_factory=OptimizerSection)
    workers: int | Literal["auto"] = "auto"
    store_root: str | None = None
    streaming: StreamingSection = field(default_factory=StreamingSection)
    source: str = field(default="<experiment>", compare=False)


def _search(search: Search | None) -> dict[str, Any] | None:
    if search is None:
        return None
    return {n: ("full" if r is None else [r[0], r[1]]) for n, r in search}


def _drop_none(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if v is not None and v != {}}


PHYSICS_KEYS: tuple[str, ...] = tuple(f.name for f in fields(PhysicsSettings))
"""The ``[simulation]`` keys of the physics (:class:`PhysicsSettings`' fields)."""
CONTROL_KEYS: tuple[str, ...] = tuple(f.name for f in fields(SimSettings)
                                      if f.name not in ("physics", "servo"))
"""The ``[simulation]`` keys of the controller and the checks (:class:`SimSettings`')."""
SERVO_KEYS: tuple[str, ...] = tuple(f.name for f in fields(ServoParams) if f.name != "dt_s")
"""The ``[simulation.servo]`` keys (:class:`ServoParams`' fields; its ``dt_s`` is the
physics step's)."""
OVERLAP_KEY = "max_start_overlap_mm"
"""The key whose ``false`` turns the start-overlap check off (None in the settings)."""


def simulation_dict(s: SimSettings) -> dict[str, Any]:
    """The ``[simulation]`` table of settings (physics and controller keys, ``servo`` table).

    The keys are the settings' fields (:data:`PHYSICS_KEYS`, :data:`CONTROL_KEYS`,
    :data:`SERVO_KEYS`); the reader of the table is
    :func:`legbots_core.experiment.parse.parse_simulation`.
    """
    out: dict[str, Any] = {k: getattr(s.physics, k) for k in PHYSICS_KEYS}
    out.update({k: getattr(s, k) for k in CONTROL_KEYS})
    if out[OVERLAP_KEY] is None:  # JSON-native and the file's own spelling: false, no check
        out[OVERLAP_KEY] = False
    out["servo"] = {k: getattr(s.servo, k) for k in SERVO_KEYS}
    return out


def to_dict(e: Experiment) -> dict[str, Any]:
    """The experiment in the file schema, every default written out (None values omitted).

    ``parse_mapping(to_dict(e))`` gives back ``e``.
    """
    o, b = e.optimizer, e.budget
    return {
        "experiment": _drop_none({"name": e.name, "seed": e.seed,
                                  "description": e.description or None}),
        "robot": _drop_none({e.robot.kind: e.robot.ref, "search": _search(e.robot.search),
                             "fixed": dict(e.robot.fixed)}),
        # The defaults of keys added later (objectives, the optimizer's name) are left out,
        # so that the run ids of experiments written before them stay what they were.
        "task": _drop_none({"name": e.task.name, "duration_s": e.task.duration_s,
                            "score": e.task.score,
                            "objectives": list(e.task.objectives) or None}),
        "gait": _drop_none({"search": _search(e.gait.search), "fixed": dict(e.gait.fixed)}),
        "simulation": simulation_dict(e.simulation),
        "optimizer": _drop_none({"restarts": o.restarts, "bipop": o.bipop,
                                 "popsize": o.popsize, "sigma0": o.sigma0, "tolfun": o.tolfun,
                                 "tolx": o.tolx, "elitism": o.elitism, "x0": o.x0,
                                 "name": None if o.name == "bipop" else o.name}),
        "budget": _drop_none({"max_evaluations": b.max_evaluations,
                              "max_wall_s": b.max_wall_s,
                              "evaluation_timeout_s": b.evaluation_timeout_s}),
        "workers": {"count": e.workers},
        "store": _drop_none({"root": e.store_root}),
        "streaming": {"enabled": e.streaming.enabled, "endpoint": e.streaming.endpoint,
                      "rate_hz": e.streaming.rate_hz, "max_wall_hz": e.streaming.max_wall_hz},
    }


def canonical_json(data: Any) -> str:
    """Sorted-key, compact JSON (NaN rejected): equal data give equal text in any process."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)


def identity(e: Experiment) -> dict[str, Any]:
    """What determines the run's results: :func:`to_dict` without the description, the
    workers, the store, the streaming and the wall-time limits (the final result does not
    depend on them; an evaluation's time limit only decides which of them time out, like
    the machine's speed), plus the schema version."""
    d = to_dict(e)
    d["experiment"].pop("description", None)
    d["budget"].pop("max_wall_s", None)
    d["budget"].pop("evaluation_timeout_s", None)
    for key in ("workers", "store", "streaming"):
        d.pop(key)
    d["format"] = FORMAT
    return d


def digest(e: Experiment) -> str:
    """sha256 (hex) of the canonical JSON of :func:`identity`."""
    return hashlib.sha256(canonical_json(identity(e)).encode()).hexdigest()


def run_id(e: Experiment) -> str:
    """``<name>-<first 12 hex digits of the digest>``: the same experiment, the same run."""
    return f"{e.name}-{digest(e)[:12]}"


def lineage(e: Experiment) -> str:
    """sha256 (hex) of :func:`identity` without the evaluation budget: the experiments
    that differ from ``e`` in ``budget.max_evaluations`` alone share it (a run of one of
    them can be continued as a run of another, ``legbots submit --continue``)."""
    d = identity(e)
    d["budget"].pop("max_evaluations", None)
    return hashlib.sha256(canonical_json(d).encode()).hexdigest()
