"""An experiment checked against its robot: the search space of the optimization.

The core does not import the component library, so the caller loads the robot
(``components.corpus.load(exp.robot.ref)``) and counts its legs
(``components.corpus.counts``), and :func:`bind` checks the morphology section
(names exist, fixed values in range, searched sub-ranges inside the robot's box),
the per-leg phases of the gait section and the budget against the dimension.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from legbots_core.experiment.model import Experiment, Fixed, Search
from legbots_core.experiment.parse import gait_specs, key_part
from legbots_core.experiment.reader import (
    Context,
    InvalidValueError,
    OutOfRangeError,
    UnknownKeyError,
    suggestion,
)
from legbots_core.params import Param, ParamSpace
from legbots_core.robot.spec import RobotSpec
from legbots_core.sim.episode import TASKS
from legbots_core.strategy.bipop import default_popsize
from legbots_core.strategy.settings import StrategySettings


@dataclass(frozen=True)
class SearchSpace:
    """What the optimizer searches and what stays fixed.

    Attributes:
        morphology: searched robot parameters (narrowed ranges), in the robot's order.
        gait: searched controller parameters, in gait_space order.
        morphology_fixed: every robot parameter not searched: fixed or at its default,
            rounded to the parameter's own quantum.
        gait_fixed: controller parameters held fixed.
        gait_defaults: the robot file's ``[gait]`` values of the controller parameters
            neither searched nor fixed (the others take the controller's defaults in
            the simulation).
    """

    morphology: ParamSpace
    gait: ParamSpace
    morphology_fixed: Fixed
    gait_fixed: Fixed
    gait_defaults: Fixed = ()

    @property
    def dimension(self) -> int:
        """d: morphology then gait coordinates of the normalized vector."""
        return self.morphology.dim + self.gait.dim

    def defaults(self) -> NDArray[np.float64]:
        """(d,) normalized vector of the defaults (the optimizer's ``x0 = "defaults"``)."""
        return np.concatenate([self.morphology.normalize({}), self.gait.normalize({})])

    def decode(self, u: ArrayLike) -> tuple[dict[str, float], dict[str, float]]:
        """(robot values, gait values) of a normalized vector, fixed values included.

        Robot values are rounded to each parameter's own quantum (whole mm and
        degrees; a ratio stays continuous), as the compiler rounds them, so that equal
        robots give equal requests; gait values are continuous.

        Args:
            u: (d,) vector in [0, 1]^d.

        Raises:
            ParameterError: wrong length or an entry outside [0, 1].
        """
        arr = np.asarray(u, dtype=np.float64)
        if arr.shape != (self.dimension,):
            self.morphology.denormalize(arr)  # raises with the expected length
        m = self.morphology.dim
        searched = self.morphology.denormalize(arr[:m])
        robot = {**dict(self.morphology_fixed),
                 **{n: self.morphology[n].quantize(v) for n, v in searched.items()}}
        gait = {**dict(self.gait_defaults), **dict(self.gait_fixed),
                **self.gait.denormalize(arr[m:])}
        return robot, gait


def _narrow(spec: Param, rng: tuple[float, float] | None) -> Param:
    if rng is None:
        return spec
    low, high = rng
    return replace(spec, min=low, max=high, default=min(max(spec.default, low), high))


def _space(ctx: Context, key: str, search: Search | None, fixed: Fixed,
           specs: Mapping[str, Param], what: str) -> ParamSpace:
    for name, value in fixed:
        k = f"{key}.fixed.{key_part(name)}"
        spec = _spec(ctx, k, name, specs, what)
        if not spec.min <= value <= spec.max:
            raise ctx.error(OutOfRangeError, k, f"{value:g} is out of range: expected a number "
                            f"in [{spec.min:g}, {spec.max:g}] {spec.unit}")
    if search is None:
        held = {n for n, _ in fixed}
        return ParamSpace(tuple(s for n, s in specs.items() if n not in held))
    out = []
    for name, rng in search:
        k = f"{key}.search.{key_part(name)}"
        spec = _spec(ctx, k, name, specs, what)
        if rng is not None and not spec.min <= rng[0] < rng[1] <= spec.max:
            raise ctx.error(OutOfRangeError, k, f"[{rng[0]:g}, {rng[1]:g}] is not inside the "
                            f"parameter's range [{spec.min:g}, {spec.max:g}] {spec.unit}")
        out.append(_narrow(spec, rng))
    order = list(specs)
    return ParamSpace(tuple(sorted(out, key=lambda s: order.index(s.name))))


def _spec(ctx: Context, key: str, name: str, specs: Mapping[str, Param],
          what: str) -> Param:
    if name not in specs:
        raise ctx.error(UnknownKeyError, key, f"unknown {what}{suggestion(name, specs)}; "
                        f"known: {', '.join(specs) or 'none'}")
    return specs[name]


def robot_specs(spec: RobotSpec) -> dict[str, Param]:
    """The robot's searchable parameters (those with min < max), each with its own
    quantum (``Param.step``)."""
    return {p.name: p for p in spec.params if p.min < p.max}


def robot_gait_specs(specs: Mapping[str, Param], spec: RobotSpec) -> dict[str, Param]:
    """The controller's parameters with the robot file's ``[gait]`` values as defaults.

    A default outside a searched sub-range is clamped into it (see ``_narrow``).
    """
    return {n: s if n not in spec.gait else
            replace(s, default=spec.gait[n])
            for n, s in specs.items()}


def bind(exp: Experiment, spec: RobotSpec, n_legs: int, ctx: Context | None = None) -> SearchSpace:
    """Check the experiment against its robot and build the search space.

    Args:
        exp: the parsed experiment.
        spec: the loaded robot (``components.corpus.load``).
        n_legs: the robot's number of legs (``components.corpus.counts(spec)[0]``).
        ctx: error context (file and line finder); defaults to the experiment's source.

    Raises:
        ExperimentError: unknown robot or gait parameter, a fixed value or a sub-range
            outside the robot's box, nothing to search, or a budget smaller than one
            generation.
    """
    c = ctx or Context(exp.source)
    morph = robot_specs(spec)
    single = {p.name: p for p in spec.params if p.min >= p.max}
    for name, _ in exp.robot.search or ():
        if name in single:
            raise c.error(InvalidValueError, f"robot.search.{name}",
                          f"'{name}' has a single value ({single[name].min:g}); it cannot be "
                          "searched")
    fixed_morph = tuple((n, v) for n, v in exp.robot.fixed)
    for name, value in fixed_morph:
        if name in single and value != single[name].min:
            raise c.error(OutOfRangeError, f"robot.fixed.{name}", f"{value:g} is out of range: "
                          f"'{name}' has the single value {single[name].min:g}")
    _space(c, "robot", (), tuple((n, v) for n, v in fixed_morph if n not in single), morph,
           f"robot parameter of {spec.name}")
    morphology = _space(c, "robot", exp.robot.search, (), morph,
                        f"robot parameter of {spec.name}")
    if exp.robot.search is None:
        morphology = ParamSpace(tuple(s for s in morphology.specs
                                      if s.name not in dict(fixed_morph)))
    checkpoints = TASKS[exp.task.name].name == "checkpoints"
    specs = robot_gait_specs(gait_specs(checkpoints, n_legs), spec)
    gait = _space(c, "gait", exp.gait.search, exp.gait.fixed, specs,
                  f"gait parameter for {n_legs} legs")
    held = dict(fixed_morph)
    searched = set(morphology.names)
    morph_fixed = tuple((p.name, p.quantize(held.get(p.name, p.default))) for p in spec.params
                        if p.name not in searched)
    taken = set(gait.names) | {n for n, _ in exp.gait.fixed}
    gait_defaults = tuple((n, v) for n, v in spec.gait.items() if n in specs and n not in taken)
    space = SearchSpace(morphology, gait, morph_fixed, exp.gait.fixed, gait_defaults)
    if space.dimension == 0:
        raise c.error(InvalidValueError, "robot.search", "nothing to search: every robot and "
                      "gait parameter is fixed")
    _check_budget(exp, space.dimension, c)
    return space


def _check_budget(exp: Experiment, dimension: int, c: Context) -> None:
    o, limit = exp.optimizer, exp.budget.max_evaluations
    first = (o.popsize or default_popsize(dimension)) + (1 if o.elitism == "initial" else 0)
    if limit is not None and limit < first:
        raise c.error(OutOfRangeError, "budget.max_evaluations",
                      f"{limit} is smaller than one generation ({first} evaluations for "
                      f"dimension {dimension})")


def strategy_settings(exp: Experiment, space: SearchSpace) -> StrategySettings:
    """The strategy's settings for a bound experiment (optimizer section, seed, budget).

    ``x0 = "defaults"`` starts every run from the normalized defaults of the search
    space; ``"random"`` lets the strategy draw a start per run from the seed.
    """
    o = exp.optimizer
    x0 = tuple(float(v) for v in space.defaults()) if o.x0 == "defaults" else None
    return StrategySettings(dimension=space.dimension, x0=x0, sigma0=o.sigma0, seed=exp.seed,
                            restarts=o.restarts, bipop=o.bipop, popsize=o.popsize,
                            tolfun=o.tolfun, tolx=o.tolx,
                            max_evaluations=exp.budget.max_evaluations,
                            elitism=o.elitism == "initial", name=o.name,
                            objectives=max(1, len(exp.task.objectives)))
