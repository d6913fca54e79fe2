"""Experiment files: TOML parsed once into a frozen :class:`Experiment`, strictly.

Sections (``experiments/README.md`` lists the examples)::

    [experiment]  name, seed (≥ 1, default 1), description
    [robot]       id = "r01" or path = "robot.toml"; search; [robot.fixed] NAME = value
    [task]        name (walk, walk-energy, checkpoints, checkpoints-energy),
                  duration_s (default: the task's), score (default: the task's),
                  objectives (several: a Pareto search, e.g. ["distance", "energy"])
    [gait]        search; [gait.fixed] NAME = value (e.g. freq = 0.5)
    [simulation]  physics and controller settings; [simulation.servo] servo constants
    [optimizer]   name (bipop, tpe, optuna-cmaes, nsga2, random), restarts, bipop,
                  popsize, sigma0, tolfun, tolx, elitism, x0
    [budget]      max_evaluations and/or max_wall_s (at least one); evaluation_timeout_s
    [workers]     count = N or "auto"
    [store]       root (a directory or an fsspec URL)
    [streaming]   enabled, endpoint, rate_hz, max_wall_hz

``search`` is ``"all"`` (the default: every parameter that is not fixed), an array
of names (each on its full range) or a table ``NAME = "full" | [low, high]`` (a
narrower range, in the parameter's unit). Required: [experiment] name, [robot],
[task] name, [budget]. Gait names are checked here; robot parameter names need the
robot (:mod:`legbots_core.experiment.binding`). A file with a ``[campaign]`` section
is a campaign (:mod:`legbots_core.experiment.campaign`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, cast

from legbots_core import inputs
from legbots_core.experiment.model import (
    CONTROL_KEYS,
    OVERLAP_KEY,
    PHYSICS_KEYS,
    SERVO_KEYS,
    BudgetSection,
    Experiment,
    GaitSection,
    OptimizerSection,
    Range,
    RobotSection,
    Search,
    StreamingSection,
    TaskSection,
)
from legbots_core.experiment.reader import (
    Context,
    InvalidValueError,
    Locator,
    MissingKeyError,
    OutOfRangeError,
    Table,
    UnknownKeyError,
    WrongTypeError,
    as_float,
    parse_toml,
    suggestion,
    type_name,
)
from legbots_core.gait import gait_space
from legbots_core.objectives import OBJECTIVES
from legbots_core.params import Param
from legbots_core.ranges import ranges
from legbots_core.scores import SCORES
from legbots_core.servo import ServoParams
from legbots_core.sim.episode import START_STATES, TASKS, SimSettings
from legbots_core.sim.world import PhysicsSettings
from legbots_core.strategy.settings import OPTIMIZERS, SINGLE_OBJECTIVE, OptimizerName

SECTIONS = ("experiment", "robot", "task", "gait", "simulation", "optimizer", "budget",
            "workers", "store", "streaming")
"""Top-level sections of an experiment file."""
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}"
"""Experiment, campaign and variant names."""
ENDPOINT_PATTERN = r"(tcp|udp|tls|quic|ws)/[^\s/:]+:([0-9]{1,5})"
_MAX_PHASES = 64


def _score_family(score: str) -> str:
    return "checkpoints" if score.startswith("checkpoints") else "walk"


def _experiment(doc: Table, out: dict[str, Any]) -> None:
    t = doc.table("experiment", ("name", "seed", "description"), required=True)
    out["name"] = t.string("name", pattern=NAME_PATTERN,
                           hint="letters, digits, '.', '_' or '-' (at most 100)")
    out["seed"] = t.integer("seed", 1, low=1, high=inputs.MAX_SEED)
    out["description"] = t.string("description", "")


def _robot(doc: Table, base_dir: Path | None) -> RobotSection:
    t = doc.table("robot", ("id", "path", "search", "fixed"), required=True)
    if t.has("id") == t.has("path"):
        raise t.ctx.error(MissingKeyError if not t.has("id") else InvalidValueError, "robot",
                          "give exactly one of robot.id (a corpus id such as 'r01') "
                          "or robot.path (a robot file)")
    kind: Literal["id", "path"] = "id" if t.has("id") else "path"
    if kind == "id":
        ref = t.string("id", pattern=r"[A-Za-z0-9_-]+", hint="a corpus id such as 'r01'")
    else:
        ref = t.string("path", pattern=r".*\S.*", hint="a path to a robot file")
        if base_dir is not None and not os.path.isabs(ref):
            ref = os.path.normpath(base_dir / ref)
    search = _search_table(t, None)
    fixed = tuple(sorted((n, _fixed_value(t, n, None)) for n in t.mapping("fixed")))
    _no_overlap(t, search, fixed)
    return RobotSection(ref, kind, search, fixed)


def _fixed_value(t: Table, name: str, spec: Param | None) -> float:
    values = t.mapping("fixed")
    fixed = Table(values, t.key("fixed"), t.ctx, list(values))
    if spec is None:
        return fixed.number(name)
    return fixed.number(name, low=spec.min, high=spec.max)


def _search_table(t: Table, specs: Mapping[str, Param] | None) -> Search | None:
    """Read ``search``; ``specs`` (when known) checks the names and the sub-ranges."""
    if not t.has("search"):
        return None
    raw = t.data["search"]
    key = t.key("search")
    if raw == "all":
        return None
    if isinstance(raw, list):
        items: list[tuple[str, Any]] = []
        for i, name in enumerate(raw):
            if not isinstance(name, str):
                raise t.ctx.error(WrongTypeError, f"{key}[{i}]",
                                  f"expected a parameter name (a string), got {type_name(name)}")
            items.append((name, "full"))
    elif isinstance(raw, dict):
        items = list(raw.items())
    else:
        raise t.ctx.error(WrongTypeError, key, "expected \"all\", an array of parameter names or "
                          f"a table NAME = \"full\" | [low, high], got {type_name(raw)}")
    out: list[tuple[str, Range | None]] = []
    seen: set[str] = set()
    for name, value in items:
        k = f"{key}.{name}"
        if name in seen:
            raise t.ctx.error(InvalidValueError, k, "listed twice")
        seen.add(name)
        spec = _known(t.ctx, k, name, specs)
        out.append((name, _range(t.ctx, k, value, spec)))
    return tuple(sorted(out, key=lambda item: item[0]))  # the order carries no meaning


def _known(ctx: Context, key: str, name: str,
           specs: Mapping[str, Param] | None) -> Param | None:
    if specs is None or name in specs:
        return specs[name] if specs is not None else None
    raise ctx.error(UnknownKeyError, key, f"unknown parameter{suggestion(name, specs)}; "
                    f"known: {', '.join(specs)}")


def _range(ctx: Context, key: str, value: Any, spec: Param | None) -> Range | None:
    if value == "full":
        return None
    ok = isinstance(value, list) and len(value) == 2 and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ctx.error(WrongTypeError, key, "expected \"full\" or a range [low, high] of two "
                        f"numbers, got {type_name(value)}")
    low, high = as_float(value[0]), as_float(value[1])
    box = (spec.min, spec.max) if spec is not None else (-float("inf"), float("inf"))
    if not (box[0] <= low < high <= box[1]):
        within = f" within [{box[0]:g}, {box[1]:g}] {spec.unit}" if spec is not None else ""
        raise ctx.error(OutOfRangeError, key, f"[{low:g}, {high:g}] is not a range low < high"
                        f"{within}")
    return (low, high)


def _no_overlap(t: Table, search: Search | None, fixed: tuple[tuple[str, float], ...]) -> None:
    searched = {n for n, _ in search or ()}
    for name, _ in fixed:
        if name in searched:
            raise t.ctx.error(InvalidValueError, f"{t.key('fixed')}.{name}",
                              f"'{name}' is both searched ({t.key('search')}) and fixed")


def _task(doc: Table) -> TaskSection:
    t = doc.table("task", ("name", "duration_s", "score", "objectives"), required=True)
    name = t.string("name", choices=list(TASKS))
    base = TASKS[name]
    limit = inputs.max_duration_s()
    try:
        duration = t.number("duration_s", base.duration_s, low=0.0, high=limit, low_open=True)
    except OutOfRangeError as e:
        if t.data["duration_s"] > limit:  # too long, not nonsense: say how to allow it
            raise OutOfRangeError(e.source, e.key, f"{e.reason} (set ${inputs.ENV_MAX_DURATION}"
                                  " to allow longer episodes)", e.line) from None
        raise
    family = [s for s in SCORES if _score_family(s) == base.name]
    score = t.string("score", base.score, choices=family)
    return TaskSection(name, duration, score, _objectives(t, base.name))


def _objectives(t: Table, family: Literal["walk", "checkpoints"]) -> tuple[str, ...]:
    """``[task] objectives``: two or more distinct names of the family's objectives."""
    if not t.has("objectives"):
        return ()
    raw = t.array("objectives")
    known = list(OBJECTIVES[family])
    names: list[str] = []
    for i, name in enumerate(raw):
        key = f"objectives[{i}]"
        if not isinstance(name, str):
            raise t.error(WrongTypeError, key, f"expected an objective name, got {name!r}")
        if name not in known:
            raise t.error(InvalidValueError, key, f"{name!r} is not an objective of the "
                          f"{family} tasks: one of {', '.join(map(repr, known))}"
                          f"{suggestion(name, known)}")
        if name in names:
            raise t.error(InvalidValueError, key, f"{name!r} is named twice")
        names.append(name)
    if len(names) < 2:
        raise t.error(InvalidValueError, "objectives", "expected two or more objectives (one "
                      "objective is the task's score: leave objectives out)")
    return tuple(names)


def gait_specs(checkpoints: bool, n_legs: int = _MAX_PHASES) -> dict[str, Param]:
    """Controller parameters by name for up to ``n_legs`` legs (the p_k phases up to n)."""
    return {s.name: s for s in gait_space(n_legs, checkpoints=checkpoints).specs}


def _gait_names(t: Table) -> list[tuple[str, str]]:
    """(key path, name) of every parameter named in the gait section (search and fixed)."""
    raw = t.data.get("search")
    if isinstance(raw, list):  # an array: name its entries by index
        search = [(t.key(f"search[{i}]"), n) for i, n in enumerate(raw) if isinstance(n, str)]
    elif isinstance(raw, dict):
        search = [(t.key(f"search.{key_part(n)}"), n) for n in raw if isinstance(n, str)]
    else:
        search = []
    return [*((t.key(f"fixed.{key_part(n)}"), n) for n in t.mapping("fixed")), *search]


def key_part(name: str) -> str:
    """A key as written in a TOML key path: bare when it can be, else quoted (``" x"``)."""
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else json.dumps(name)


def _gait(doc: Table, checkpoints: bool) -> GaitSection:
    t = doc.table("gait", ("search", "fixed"))
    specs = gait_specs(checkpoints)
    plain = [n for n in specs if not re.fullmatch(r"p\d+", n)]
    steer_only = set(gait_specs(True, 1)) - set(gait_specs(False, 1))
    for key, name in _gait_names(t):
        if name in specs:
            continue
        if name in steer_only:
            hint = " (only used by the checkpoints tasks)"
        elif name == "p1":
            hint = " (leg 1 is the phase reference: its phase is 0)"
        else:
            hint = suggestion(name, [*plain, "p2"])
        raise t.ctx.error(UnknownKeyError, key, f"unknown gait parameter{hint}; known: "
                          f"{', '.join(plain)} and p2..pN (the phases of legs 2..N)")
    search = _search_table(t, specs)
    fixed = tuple(sorted((n, _fixed_value(t, n, specs[n])) for n in t.mapping("fixed")))
    _no_overlap(t, search, fixed)
    return GaitSection(search, fixed)


# The keys of [simulation] and [simulation.servo] are the settings' fields, and their
# bounds the ranges the fields declare (legbots_core.ranges): one list, one set of bounds.
_RANGED = tuple(k for k in ranges(SimSettings) if k != OVERLAP_KEY)  # false: its own reader


def _values(t: Table, cls: type, names: tuple[str, ...], defaults: object) -> dict[str, Any]:
    """The values of ``names`` in ``t``: booleans, or numbers in the ranges ``cls`` declares."""
    bounds = ranges(cls)
    out: dict[str, Any] = {}
    for key in names:
        default = getattr(defaults, key)
        if isinstance(default, bool):
            out[key] = t.boolean(key, default)
            continue
        r = bounds[key]
        if isinstance(default, int):
            out[key] = t.integer(key, default, low=None if r.low is None else int(r.low),
                                 high=None if r.high is None else int(r.high))
        else:
            out[key] = t.number(key, default, low=r.low, high=r.high, low_open=r.low_open,
                                high_open=r.high_open)
    return out


def _simulation(doc: Table) -> SimSettings:
    base = SimSettings()
    t = doc.table("simulation", [*PHYSICS_KEYS, *CONTROL_KEYS, "servo"])
    physics = PhysicsSettings(**_values(t, PhysicsSettings, PHYSICS_KEYS, base.physics))
    servo_t = t.table("servo", list(SERVO_KEYS))
    servo = dataclasses.replace(base.servo, dt_s=physics.dt_s,
                                **_values(servo_t, ServoParams, SERVO_KEYS, ServoParams()))
    control = _values(t, SimSettings, _RANGED, base)
    ik = cast(Literal["dls", "stochastic"], t.string("ik", base.ik, choices=("dls", "stochastic")))
    start = cast(Literal["zero-pose", "posture"], t.string("start", base.start,
                                                           choices=START_STATES))
    steps = control["control_hz"] * physics.dt_s
    if abs(round(1.0 / steps) * steps - 1.0) > 1e-9:
        raise t.error(InvalidValueError, "control_hz", f"{control['control_hz']:g} Hz is not a "
                      f"whole number of {physics.dt_s:g} s physics steps")
    return SimSettings(physics=physics, servo=servo, ik=ik, start=start,
                       max_start_overlap_mm=_max_overlap(t, base.max_start_overlap_mm),
                       **control)


def parse_simulation(table: Mapping[str, Any], source: str = "<request>") -> SimSettings:
    """A ``[simulation]`` table on its own (an evaluation request's, a ledger's), read as
    strictly as in an experiment file: unknown keys, wrong types and values outside
    the settings' declared ranges are errors naming the key path and what was
    expected; missing keys take their defaults. ``parse_simulation(simulation_dict(s))``
    gives back ``s``.

    Raises:
        ExperimentError: ``SOURCE: simulation.KEY: what is wrong``.
    """
    return _simulation(Table({"simulation": dict(table)}, "", Context(source), ("simulation",)))


def _max_overlap(t: Table, default: float | None) -> float | None:
    """``max_start_overlap_mm``: a depth in mm in its declared range, or ``false`` (no
    check: None)."""
    if t.data.get(OVERLAP_KEY) is False:
        return None
    if isinstance(t.data.get(OVERLAP_KEY), bool):
        raise t.error(InvalidValueError, OVERLAP_KEY,
                      "expected a depth in mm, or false to turn the check off")
    r = ranges(SimSettings)[OVERLAP_KEY]
    return t.opt_number(OVERLAP_KEY, low=r.low, high=r.high) if OVERLAP_KEY in t.data \
        else default


def _optimizer(doc: Table) -> OptimizerSection:
    t = doc.table("optimizer", ("name", "restarts", "bipop", "popsize", "sigma0", "tolfun",
                                "tolx", "elitism", "x0"))
    d = OptimizerSection()
    return OptimizerSection(
        name=cast(OptimizerName, t.string("name", d.name, choices=OPTIMIZERS)),
        restarts=t.integer("restarts", d.restarts, low=0, high=100),
        bipop=t.boolean("bipop", d.bipop),
        popsize=t.opt_integer("popsize", low=2, high=100_000),
        sigma0=t.opt_number("sigma0", low=0.0, high=1.0, low_open=True),
        tolfun=t.number("tolfun", d.tolfun, low=0.0),
        tolx=t.number("tolx", d.tolx, low=0.0),
        elitism=cast(Literal["initial", "none"], t.string("elitism", d.elitism,
                                                          choices=("initial", "none"))),
        x0=cast(Literal["defaults", "random"], t.string("x0", d.x0,
                                                        choices=("defaults", "random"))))


def _budget(doc: Table) -> BudgetSection:
    t = doc.table("budget", ("max_evaluations", "max_wall_s", "evaluation_timeout_s"),
                  required=True)
    b = BudgetSection(t.opt_integer("max_evaluations", low=1, high=10**12),
                      t.opt_number("max_wall_s", low=0.0, low_open=True),
                      t.opt_number("evaluation_timeout_s", low=0.0, low_open=True))
    if b.max_evaluations is None and b.max_wall_s is None:
        raise t.ctx.error(MissingKeyError, "budget", "empty budget: give max_evaluations "
                          "(an integer ≥ 1) and/or max_wall_s (seconds > 0)")
    return b


def _workers(doc: Table) -> int | Literal["auto"]:
    t = doc.table("workers", ("count",))
    if t.data.get("count", "auto") == "auto":
        return "auto"
    if isinstance(t.data["count"], str):
        raise t.error(InvalidValueError, "count", f"{t.data['count']!r} is not valid: expected "
                      "an integer ≥ 1 or \"auto\"")
    return t.integer("count", low=1, high=4096)


def _streaming(doc: Table) -> StreamingSection:
    t = doc.table("streaming", ("enabled", "endpoint", "rate_hz", "max_wall_hz"))
    d = StreamingSection()
    endpoint = t.string("endpoint", d.endpoint, pattern=ENDPOINT_PATTERN,
                        hint="a zenoh endpoint PROTO/HOST:PORT such as 'tcp/127.0.0.1:7447'")
    m = re.fullmatch(ENDPOINT_PATTERN, endpoint)
    if m and not 0 < int(m.group(2)) < 65536:
        raise t.error(OutOfRangeError, "endpoint", f"port {m.group(2)} is not in [1, 65535]")
    refusal = inputs.listen_refusal(endpoint)
    if refusal is not None:
        raise t.error(InvalidValueError, "endpoint", f"refused: {refusal}")
    return StreamingSection(t.boolean("enabled", d.enabled), endpoint,
                            t.number("rate_hz", d.rate_hz, low=0.0, high=1000.0),
                            t.number("max_wall_hz", d.max_wall_hz, low=0.0, high=1000.0))


def parse_mapping(data: Mapping[str, Any], ctx: Context | None = None,
                  base_dir: Path | None = None) -> Experiment:
    """Build an experiment from parsed TOML (or from :func:`to_dict`'s output).

    Args:
        data: the document.
        ctx: error context (file name, line finder).
        base_dir: directory that relative robot paths are joined to.

    Raises:
        ExperimentError: any invalid, unknown or missing entry (the subclass says which kind).
    """
    c = ctx or Context("<experiment>")
    doc = Table(data, "", c, SECTIONS)
    head: dict[str, Any] = {}
    _experiment(doc, head)
    robot = _robot(doc, base_dir)
    the_task = _task(doc)
    gait = _gait(doc, TASKS[the_task.name].name == "checkpoints")
    store_t = doc.table("store", ("root",))
    store = store_t.string("root", pattern=r".*\S.*", hint="a directory or an fsspec URL") \
        if store_t.has("root") else None
    optimizer, budget = _optimizer(doc), _budget(doc)
    _optimizer_fits(c, optimizer, the_task, budget)
    return Experiment(name=head["name"], seed=head["seed"], description=head["description"],
                      robot=robot, task=the_task, gait=gait, simulation=_simulation(doc),
                      optimizer=optimizer, budget=budget, workers=_workers(doc),
                      store_root=store, streaming=_streaming(doc), source=c.source)


def _optimizer_fits(c: Context, o: OptimizerSection, t: TaskSection, b: BudgetSection) -> None:
    """The optimizer can run this task and budget: one objective for BIPOP and Optuna's
    CMA-ES, an evaluation budget for every optimizer but BIPOP."""
    if len(t.objectives) > 1 and o.name in SINGLE_OBJECTIVE:
        multi = ", ".join(repr(n) for n in OPTIMIZERS if n not in SINGLE_OBJECTIVE)
        if o.name == "bipop":  # the default, perhaps not written: point at the objectives
            raise c.error(InvalidValueError, "task.objectives",
                          f"{len(t.objectives)} objectives need a multi-objective optimizer: "
                          f"set [optimizer] name to one of {multi} ('bipop' optimizes one)")
        raise c.error(InvalidValueError, "optimizer.name",
                      f"{o.name!r} optimizes one objective, and task.objectives names "
                      f"{len(t.objectives)}: choose one of {multi}")
    if o.name != "bipop" and b.max_evaluations is None:
        raise c.error(MissingKeyError, "budget.max_evaluations",
                      f"optimizer {o.name!r} needs a budget of evaluations (an integer ≥ 1)")


def parse_experiment(text: str, source: str = "<experiment>",
                     base_dir: Path | None = None) -> Experiment:
    """Parse the text of an experiment file (not a campaign).

    Raises:
        ExperimentError: invalid TOML or an invalid experiment.
    """
    data = parse_toml(text, source)
    if "campaign" in data:
        raise Context(source, Locator(text)).error(
            InvalidValueError, "campaign", "this is a campaign file: expand it with "
            "legbots_core.experiment.campaign.load_runs")
    return parse_mapping(data, Context(source, Locator(text)), base_dir)


def read_text(path: str | Path) -> str:
    """The text of an experiment file.

    Raises:
        ExperimentError: the file cannot be read or is not UTF-8.
    """
    try:
        return inputs.read_text(path)
    except inputs.InputFileError as e:
        raise InvalidValueError(e.source, "", e.reason, e.line) from None


def load_experiment(path: str | Path) -> Experiment:
    """Read an experiment file (relative robot paths are taken from its directory).

    Raises:
        ExperimentError: unreadable file, invalid TOML or an invalid experiment.
    """
    return parse_experiment(read_text(path), str(path), Path(path).parent)
