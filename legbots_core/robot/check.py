"""Validate a parsed robot file against a component registry.

Checks what the file alone cannot tell: the components exist, their
parameters exist and cover the robot parameters' ranges, the anchors named by
each joint exist, and each joint pairs one male with one female anchor of the
same connector. Components are built (CSG only, nothing is meshed) at the
robot's defaults to read their anchors.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from legbots_core import inputs
from legbots_core.component import Build, Component, Registry
from legbots_core.errors import ComponentError
from legbots_core.experiment.reader import Locator, suggestion
from legbots_core.geometry import csg
from legbots_core.robot.spec import (
    NodeSpec,
    RobotFileError,
    RobotSpec,
    check_gait,
    load_robot_file,
)


def node_values(node: NodeSpec, robot_values: Mapping[str, float]) -> dict[str, float]:
    """The component parameter values of ``node`` with robot parameters substituted."""
    return {k: robot_values[v] if isinstance(v, str) else float(v)
            for k, v in node.params.items()}


def _component(spec: RobotSpec, registry: Registry, node: NodeSpec) -> Component:
    comp = registry.get(node.component)
    if comp is None:
        known = ", ".join(sorted(registry)) or "none"
        raise RobotFileError(spec.source, f"{node.key}.component",
                             f"unknown component {node.component!r}"
                             f"{suggestion(node.component, registry)} (known: {known})")
    for pname, pv in node.params.items():
        key = f"{node.key}.params.{pname}"
        try:
            cp = comp.param(pname)
        except ComponentError as e:
            raise RobotFileError(spec.source, key, e.reason) from None
        if isinstance(pv, str):
            rp = spec.param(pv)
            if rp.min < cp.min or rp.max > cp.max:
                raise RobotFileError(
                    spec.source, key, f"robot parameter {pv} [{rp.min:g}, {rp.max:g}] exceeds "
                                      f"{comp.name}.{pname}'s range [{cp.min:g}, {cp.max:g}]")
        elif not cp.min <= cp.quantize(pv) <= cp.max:
            raise RobotFileError(spec.source, key, f"{pv:g} is outside {comp.name}.{pname}'s "
                                                   f"range [{cp.min:g}, {cp.max:g}]")
    return comp


def anchors_by_name(build: Build, cache: dict[int, dict[str, csg.MarkerFrame]]
                    ) -> dict[str, csg.MarkerFrame]:
    """``build``'s anchors by name, walked once per build (``cache`` is keyed by id)."""
    if id(build) not in cache:
        cache[id(build)] = {a.name: a for a in build.anchors()}
    return cache[id(build)]


def _anchor(spec: RobotSpec, build: Build, name: str, key: str,
            cache: dict[int, dict[str, csg.MarkerFrame]]) -> csg.MarkerFrame:
    anchors = anchors_by_name(build, cache)
    if name in anchors:
        return anchors[name]
    valid = ", ".join(anchors) or "none"
    raise RobotFileError(spec.source, key,
                         f"unknown anchor {name!r} of component {build.component!r} "
                         f"(valid: {valid})")


def check_robot(spec: RobotSpec, registry: Registry) -> None:
    """Validate ``spec`` against ``registry``.

    Raises:
        RobotFileError: unknown component, parameter or anchor; a robot
            parameter range the component cannot take; two male or two female
            anchors joined; mismatched connectors; a build that fails; no leg (no
            component ends in a foot tip); a ``[gait]`` phase for a leg the robot
            does not have.
    """
    values = spec.defaults()
    builds: dict[str, Build] = {}
    memo: dict[tuple[str, tuple[tuple[str, float], ...]], Build] = {}
    for node in spec.nodes:
        comp = _component(spec, registry, node)
        nv = node_values(node, values)
        key = (comp.name, tuple(sorted(nv.items())))
        try:
            if key not in memo:
                memo[key] = comp.build(nv)
        except ComponentError as e:
            raise RobotFileError(spec.source, node.key, str(e)) from None
        builds[node.id] = memo[key]
    cache: dict[int, dict[str, csg.MarkerFrame]] = {}
    for node in spec.nodes:
        if node.parent is None:
            continue
        pa = _anchor(spec, builds[node.parent], node.parent_anchor, node.anchor_key, cache)
        ca = _anchor(spec, builds[node.id], node.anchor, f"{node.key}.anchor", cache)
        if pa.gender == ca.gender:
            raise RobotFileError(
                spec.source, f"{node.key}.anchor",
                f"joins two {ca.gender} anchors ({node.parent}.{pa.name} and {node.id}.{ca.name});"
                " a joint needs one male (servo shaft) and one female (horn fixation)")
        if pa.connector != ca.connector:
            raise RobotFileError(spec.source, f"{node.key}.anchor",
                                 f"connector {ca.connector!r} does not fit {pa.connector!r}")
    if not any(b.tips() for b in builds.values()):
        raise RobotFileError(spec.source, "chain", "a robot needs at least one leg, and no "
                             "component of this one ends in a foot (add a [[chain]] whose last "
                             "node is a leg component)")
    check_gait(spec.source, spec.gait, sum(len(b.tips()) for b in builds.values()))


def load_robot(path: str | Path, registry: Registry) -> RobotSpec:
    """Read, parse and validate the robot file at ``path``.

    Raises:
        RobotFileError: see :func:`~legbots_core.robot.spec.parse_robot` and
            :func:`check_robot`.
    """
    spec = load_robot_file(path)
    try:
        check_robot(spec, registry)
    except RobotFileError as e:  # the check does not see the text: find the key's line
        raise e.located(Locator(inputs.read_text(path))) from None
    return spec
