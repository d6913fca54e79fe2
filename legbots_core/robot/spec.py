"""Robot files: the TOML description of a robot as a tree of components.

A robot file holds robot-level parameters (``[params]``: default, min, max,
unit), the component tree as nodes, and leg chains repeated on several anchors
of one node (``[[chain]]``). Every non-root node is attached to its parent by
one joint (a servo): the parent's anchor ``parent_anchor`` receives the node's
anchor ``anchor``, the child turned by ``zero_deg + offset_deg`` about the
joint axis (the anchors' local +Z), the joint position limited to
``range_deg``. Component parameters are numbers or the name of a robot
parameter::

    name = "r01"
    doc = "quadruped"

    [params]
    BODY = { default = 20, min = 20, max = 100, unit = "mm" }

    [[node]]
    id = "body"
    component = "body"
    params = { Size = "BODY", Legs = 4 }

    [[chain]]                 # one copy per anchor: nodes hip1, hip2, ...
    parent = "body"
    anchors = ["leg1", "leg2", "leg3", "leg4"]

    [[chain.node]]            # parent: the chain's parent at the chain's anchor
    id = "hip"
    component = "double_u"
    params = { Height = 45 }  # anchor = "a" by default

    [[chain.node]]            # parent: the previous chain node, parent_anchor "b"
    id = "thigh"
    component = "side_to_side"
    range_deg = [-180, 0]

An optional ``[gait]`` table gives the robot's own default controller values
(names and units of :func:`legbots_core.gait.gait_space`); a parameter it does
not name keeps the controller's default. They are the gait ``legbots
evaluate`` runs when none is given and the optimizer's ``x0 = "defaults"``::

    [gait]
    z = 70        # mm, body height
    freq = 1.5    # Hz
    p3 = 0.5      # phase of leg 3 (p2..pN, N the number of legs)

This module parses and checks the file's structure (unknown keys, types,
parameter ranges, dangling references, cycles); :mod:`.check` validates it
against a component registry.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from legbots_core import inputs
from legbots_core.component import UNITS, Unit
from legbots_core.errors import LegbotsError
from legbots_core.experiment.reader import Locator, no_lines, suggestion
from legbots_core.gait import gait_space
from legbots_core.params import Param, ParameterError, resolve

DEFAULT_RANGE_DEG = (-90.0, 90.0)
"""Joint range when a robot file gives none (degrees)."""

ParamValue = float | str
"""A component parameter in a robot file: a number, or the name of a robot parameter."""


class RobotFileError(LegbotsError):
    """A robot file is invalid.

    The message reads ``FILE:LINE: KEY.PATH: what is wrong``, as an experiment file's
    (the line when the file's text is known: :func:`load_robot_file`).

    Attributes:
        source: the file (or a label for text).
        key: the key path of the offending entry (``node[2].params.Height``), or "".
        reason: what is wrong.
        line: 1-based line of the key in the file, when known.
    """

    def __init__(self, source: str, key: str, reason: str, line: int | None = None) -> None:
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {key}: {reason}" if key else f"{where}: {reason}")
        self.source = source
        self.key = key
        self.reason = reason
        self.line = line

    def located(self, locate: Callable[[str], int | None]) -> RobotFileError:
        """The same error with the line ``locate`` finds for its key (if it had none)."""
        if self.line is not None or not self.key:
            return self
        return RobotFileError(self.source, self.key, self.reason, locate(self.key))


@dataclass(frozen=True)
class NodeSpec:
    """One component instance and the joint that attaches it to its parent.

    Attributes:
        id: unique node id (chain nodes get the chain position appended: ``hip1``).
        component: registry name of the component.
        params: component parameter -> number or robot parameter name.
        parent: id of the parent node, ``None`` for the root.
        parent_anchor: the parent's anchor that receives this node.
        anchor: this node's anchor attached to the parent.
        zero_deg: joint zero: rotation of the child about the axis at position 0.
        offset_deg: fixed mounting turn of the child about the axis (added to the zero).
        range_deg: (lower, upper) joint position limits, degrees.
        key: key path of the node in its file (for error messages).
        parent_anchor_key: key path naming ``parent_anchor`` when it is not
            ``<key>.parent_anchor`` (a chain's ``anchors[i]``).
    """

    id: str
    component: str
    params: Mapping[str, ParamValue]
    parent: str | None = None
    parent_anchor: str = "b"
    anchor: str = "a"
    zero_deg: float = 0.0
    offset_deg: float = 0.0
    range_deg: tuple[float, float] = DEFAULT_RANGE_DEG
    key: str = ""
    parent_anchor_key: str = ""

    @property
    def anchor_key(self) -> str:
        """Key path of the parent anchor's name (for error messages)."""
        return self.parent_anchor_key or f"{self.key}.parent_anchor"


@dataclass(frozen=True)
class RobotSpec:
    """A parsed robot file.

    Attributes:
        name: robot name (``r01``).
        doc: one line for listings.
        params: robot-level parameters (morphology), in file order.
        nodes: every node, parents before children, the root first.
        source: where it was read from.
        gait: the robot's default controller values (the ``[gait]`` table), by name;
            names the table leaves out take the controller's defaults.
    """

    name: str
    doc: str
    params: tuple[Param, ...]
    nodes: tuple[NodeSpec, ...]
    source: str = "<robot>"
    gait: Mapping[str, float] = field(default_factory=dict)

    def param(self, name: str) -> Param:
        """The robot parameter ``name``.

        Raises:
            RobotFileError: no such parameter.
        """
        for p in self.params:
            if p.name == name:
                return p
        names = [p.name for p in self.params]
        raise RobotFileError(self.source, name, f"unknown robot parameter"
                             f"{suggestion(name, names)} (valid: {', '.join(names) or 'none'})")

    def node(self, node_id: str) -> NodeSpec:
        """The node ``node_id`` (KeyError if absent)."""
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise KeyError(node_id)

    def defaults(self) -> dict[str, float]:
        """Every robot parameter at its default."""
        return {p.name: p.default for p in self.params}

    def resolve(self, values: Mapping[str, float] | None = None) -> dict[str, float]:
        """Validate ``values`` against the robot parameters and quantize the full set
        (:func:`legbots_core.params.resolve`, as a component's).

        Raises:
            RobotFileError: unknown parameter, non-finite or out-of-range value.
        """
        try:
            return resolve(self.params, values, self.param)
        except ParameterError as e:
            raise RobotFileError(self.source, e.parameter, e.reason) from None

    def corners(self) -> tuple[dict[str, float], dict[str, float]]:
        """The min and the max corners of the parameter box."""
        return ({p.name: p.min for p in self.params}, {p.name: p.max for p in self.params})


def spec_digest(spec: RobotSpec) -> str:
    """sha256 (hex) of what a robot file says: its parameters, nodes and default gait.

    Comments, layout, the file's place and its one-line doc do not count. A run records
    it, so that a run resumed after its robot file changed is refused instead of mixing
    two robots in one ledger.
    """
    d = asdict(spec)
    d.pop("source")
    d.pop("doc")
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

_TOP_KEYS = {"name", "doc", "params", "node", "chain", "gait"}
_PARAM_KEYS = {"default", "min", "max", "unit", "doc"}
_NODE_KEYS = {"id", "component", "params", "parent", "parent_anchor", "anchor", "zero_deg",
              "offset_deg", "range_deg"}
_CHAIN_KEYS = {"parent", "anchors", "node"}


class _Reader:
    """Typed access to a parsed TOML table with key paths (and their lines) in the errors.

    The lines and the suggestions come from the experiment files' reader
    (``Locator`` and ``suggestion`` of :mod:`legbots_core.experiment.reader`), so both
    kinds of file point at a mistake the same way.
    """

    def __init__(self, source: str, locate: Callable[[str], int | None] = no_lines) -> None:
        self.source = source
        self.locate = locate

    def fail(self, key: str, reason: str) -> RobotFileError:
        return RobotFileError(self.source, key, reason, self.locate(key))

    def table(self, value: Any, key: str, allowed: set[str]) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {type(value).__name__}")
        for k in value:
            if k not in allowed:
                path = f"{key}.{k}" if key else k
                raise self.fail(path, f"unknown key{suggestion(k, allowed)} "
                                      f"(valid: {', '.join(sorted(allowed))})")
        return value

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"expected a non-empty string, got {value!r}")
        return value

    def number(self, value: Any, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise self.fail(key, f"expected a finite number, got {value!r}")
        return float(value)

    def array(self, value: Any, key: str) -> list[Any]:
        if not isinstance(value, list):
            raise self.fail(key, f"expected an array, got {type(value).__name__}")
        return value


def _param(r: _Reader, name: str, raw: Any) -> Param:
    key = f"params.{name}"
    t = r.table(raw, key, _PARAM_KEYS)
    for k in ("default", "min", "max"):
        if k not in t:
            raise r.fail(f"{key}.{k}", "missing")
    d, lo, hi = (r.number(t[k], f"{key}.{k}") for k in ("default", "min", "max"))
    unit = t.get("unit", "mm")
    if unit not in UNITS:
        raise r.fail(f"{key}.unit", f"unknown unit {unit!r} (valid: {', '.join(UNITS)})")
    if lo > hi:
        raise r.fail(key, f"min {lo:g} is above max {hi:g}")
    if not lo <= d <= hi:
        raise r.fail(f"{key}.default", f"default {d:g} is outside its range [{lo:g}, {hi:g}]")
    u: Unit = unit
    return Param(name, d, lo, hi, u, str(t.get("doc", "")))


def _node(r: _Reader, raw: Any, key: str, *, suffix: str = "", parent: str | None = None,
          parent_anchor: str | None = None) -> NodeSpec:
    t = r.table(raw, key, _NODE_KEYS - ({"parent"} if parent is not None else set()))
    for k in ("id", "component"):
        if k not in t:
            raise r.fail(f"{key}.{k}", "missing")
    params: dict[str, ParamValue] = {}
    raw_params = t.get("params", {})
    for pname, pv in r.table(raw_params, f"{key}.params", set(raw_params)
                             if isinstance(raw_params, dict) else set()).items():
        pkey = f"{key}.params.{pname}"
        params[pname] = pv if isinstance(pv, str) and pv else r.number(pv, pkey)
    rng = DEFAULT_RANGE_DEG
    if "range_deg" in t:
        arr = r.array(t["range_deg"], f"{key}.range_deg")
        if len(arr) != 2:
            raise r.fail(f"{key}.range_deg", "expected [lower, upper]")
        lo, hi = (r.number(v, f"{key}.range_deg") for v in arr)
        if not lo < hi:
            raise r.fail(f"{key}.range_deg", f"lower {lo:g} is not below upper {hi:g}")
        rng = (lo, hi)
    par = parent if parent is not None else t.get("parent")
    return NodeSpec(
        id=r.string(t["id"], f"{key}.id") + suffix,
        component=r.string(t["component"], f"{key}.component"),
        params=params,
        parent=None if par is None else r.string(par, f"{key}.parent"),
        parent_anchor=parent_anchor if parent_anchor is not None else r.string(
            t.get("parent_anchor", "b"), f"{key}.parent_anchor"),
        anchor=r.string(t.get("anchor", "a"), f"{key}.anchor"),
        zero_deg=r.number(t.get("zero_deg", 0.0), f"{key}.zero_deg"),
        offset_deg=r.number(t.get("offset_deg", 0.0), f"{key}.offset_deg"),
        range_deg=rng,
        key=key,
    )


def _chain(r: _Reader, raw: Any, key: str) -> list[NodeSpec]:
    t = r.table(raw, key, _CHAIN_KEYS)
    for k in ("parent", "anchors", "node"):
        if k not in t:
            raise r.fail(f"{key}.{k}", "missing")
    parent = r.string(t["parent"], f"{key}.parent")
    anchors = [r.string(a, f"{key}.anchors[{i}]")
               for i, a in enumerate(r.array(t["anchors"], f"{key}.anchors"))]
    nodes_raw = r.array(t["node"], f"{key}.node")
    if not anchors or not nodes_raw:
        raise r.fail(key, "a chain needs at least one anchor and one node")
    out: list[NodeSpec] = []
    for leg, anchor in enumerate(anchors, start=1):
        prev = parent
        for i, nraw in enumerate(nodes_raw):
            nkey = f"{key}.node[{i}]"
            pa = anchor if i == 0 else None
            if i == 0 and isinstance(nraw, dict) and "parent_anchor" in nraw:
                raise r.fail(f"{nkey}.parent_anchor",
                             "the first chain node attaches at the chain's anchors")
            n = _node(r, nraw, nkey, suffix=str(leg), parent=prev, parent_anchor=pa)
            if i == 0:
                n = replace(n, parent_anchor_key=f"{key}.anchors[{leg - 1}]")
            out.append(n)
            prev = n.id
    return out


def _order(r: _Reader, nodes: list[NodeSpec]) -> tuple[NodeSpec, ...]:
    """Check ids, references and the tree shape; return parents before children."""
    by_id: dict[str, NodeSpec] = {}
    for n in nodes:
        if n.id in by_id:
            raise r.fail(f"{n.key}.id", f"duplicate node id {n.id!r}")
        by_id[n.id] = n
    roots = [n for n in nodes if n.parent is None]
    if len(roots) != 1:
        raise r.fail("node", f"expected exactly one root node (without parent), found "
                             f"{len(roots)}: {', '.join(n.id for n in roots) or 'none'}")
    for n in nodes:
        if n.parent is not None and n.parent not in by_id:
            raise r.fail(f"{n.key}.parent", f"unknown node {n.parent!r}")
    for n in nodes:  # follow parents: a revisit means a cycle
        seen = [n.id]
        cur = n
        while cur.parent is not None:
            if cur.parent in seen:
                cycle = " -> ".join([*seen, cur.parent])
                raise r.fail(f"{n.key}.parent", f"cycle in the component tree: {cycle}")
            seen.append(cur.parent)
            cur = by_id[cur.parent]
    used: dict[tuple[str, str], str] = {}
    for n in nodes:
        if n.parent is not None:
            slot = (n.parent, n.parent_anchor)
            if slot in used:
                raise r.fail(n.anchor_key, f"anchor {n.parent_anchor!r} of "
                                                       f"{n.parent!r} already holds {used[slot]!r}")
            used[slot] = n.id
    out: list[NodeSpec] = [roots[0]]
    pending = [n for n in nodes if n.parent is not None]
    while pending:
        placed = {n.id for n in out}
        ready = [n for n in pending if n.parent in placed]
        out.extend(ready)
        pending = [n for n in pending if n.parent not in placed]
    return tuple(out)


MAX_LEGS = 64
"""Most legs a ``[gait]`` table may give phases for before the robot is placed
(:func:`~legbots_core.robot.check.check_robot` then checks the real leg count)."""


def check_gait(source: str, gait: Mapping[str, float], n_legs: int) -> dict[str, float]:
    """Check a ``[gait]`` table against the controller's parameters for ``n_legs`` legs.

    Returns:
        The values by name, as floats.

    Raises:
        RobotFileError: an unknown name (``gait.p5`` on a four-legged robot) or a
            value outside its range, with the key ``gait.<name>``.
    """
    space = gait_space(n_legs, checkpoints=True)
    out: dict[str, float] = {}
    for name, value in gait.items():
        try:
            out.update(space.validate({name: value}, complete=False))
        except ParameterError as e:
            raise RobotFileError(source, f"gait.{name}", e.reason) from None
    return out


def _gait(r: _Reader, raw: Any) -> dict[str, float]:
    t = r.table(raw, "gait", set(raw) if isinstance(raw, dict) else set())
    values = {name: r.number(v, f"gait.{name}") for name, v in t.items()}
    return check_gait(r.source, values, MAX_LEGS)


def parse_robot(data: Mapping[str, Any], source: str = "<robot>",
                locate: Callable[[str], int | None] = no_lines) -> RobotSpec:
    """Parse a robot file already read as a TOML table.

    Args:
        data: the parsed file.
        source: its name, for the errors.
        locate: the line of a key path in the file's text (``Locator(text)``), for the
            errors; by default none.

    Raises:
        RobotFileError: unknown key, wrong type, missing entry, default outside
            its range, dangling parameter or node reference, cycle.
    """
    r = _Reader(source, locate)
    top = r.table(dict(data), "", _TOP_KEYS)
    name = r.string(top.get("name", Path(source).stem), "name")
    raw_params = top.get("params", {})
    params = tuple(_param(r, k, v) for k, v in r.table(
        raw_params, "params", set(raw_params) if isinstance(raw_params, dict) else set()).items())
    names = {p.name for p in params}
    nodes = [_node(r, raw, f"node[{i}]")
             for i, raw in enumerate(r.array(top.get("node", []), "node"))]
    for i, raw in enumerate(r.array(top.get("chain", []), "chain")):
        nodes.extend(_chain(r, raw, f"chain[{i}]"))
    if not nodes:
        raise r.fail("node", "a robot needs at least one node")
    for n in nodes:
        for pname, pv in n.params.items():
            if isinstance(pv, str) and pv not in names:
                raise r.fail(f"{n.key}.params.{pname}",
                             f"reference to an undefined robot parameter {pv!r}"
                             f"{suggestion(pv, names)} "
                             f"(defined: {', '.join(sorted(names)) or 'none'})")
    gait = _gait(r, top.get("gait", {}))
    return RobotSpec(name, str(top.get("doc", "")), params, _order(r, nodes), source, gait)


def load_robot_file(path: str | Path) -> RobotSpec:
    """Read and parse the robot file at ``path`` (structure only; see :mod:`.check`).

    Raises:
        RobotFileError: unreadable file, TOML syntax error, or invalid structure.
    """
    try:
        text, data = inputs.load_toml(path)
    except inputs.InputFileError as e:
        line = f" (line {e.line})" if e.line and "line" not in e.reason else ""
        raise RobotFileError(e.source, "", e.reason + line) from None
    return parse_robot(data, str(path), Locator(text))
