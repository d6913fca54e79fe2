"""Campaign files: robots × tasks × variants (× seeds) expanded into experiments.

A campaign file is an experiment file without ``experiment.name``, ``robot.id`` /
``robot.path`` and ``task.name`` (the campaign sets them) plus::

    [campaign]
    name = "corpus"
    robots = ["r01", "r03", "my/robot.toml"]   # corpus ids or robot files
    tasks = ["walk", "checkpoints"]
    seeds = [1, 2]                             # optional: repeat every run per seed

    [[campaign.variant]]                       # optional; each overrides any section
    name = "low-frequency"
    gait.fixed.freq = 0.5

Runs are named ``<campaign>-<robot>-<task>[-<variant>][-s<seed>]`` (the robot is
its id or its file's stem), in the order robots, tasks, variants, seeds. A
variant's tables are merged into the base key by key (arrays and values replace).
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from legbots_core.experiment.model import Experiment
from legbots_core.experiment.parse import NAME_PATTERN, SECTIONS, parse_mapping, read_text
from legbots_core.experiment.reader import (
    Context,
    ExperimentError,
    InvalidValueError,
    Locator,
    Table,
    WrongTypeError,
    parse_toml,
    suggestion,
    type_name,
)
from legbots_core.sim.episode import TASKS

SET_BY_CAMPAIGN = ("experiment.name", "robot.id", "robot.path", "task.name")
"""Keys a campaign sets for each run (neither its base nor a variant may)."""


@dataclass(frozen=True)
class Run:
    """One experiment of a file, with the context that points errors at the file's lines.

    Attributes:
        experiment: the parsed experiment.
        context: file name and line finder (for :func:`legbots_core.experiment.binding.bind`).
        robot_key: key path where the file names the robot (``robot.id``,
            ``campaign.robots[2]``), for errors about loading it.
    """

    experiment: Experiment
    context: Context
    robot_key: str = "robot.id"


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``override`` merged in: tables key by key, anything else replaced."""
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _has(data: Mapping[str, Any], dotted: str) -> bool:
    node: Any = data
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False
        node = node[part]
    return True


def _strings(t: Table, key: str, *, choices: Mapping[str, object] | None = None) -> list[str]:
    t.need(key)
    items = t.array(key)
    if not items:
        raise t.error(InvalidValueError, key, "expected a non-empty array")
    for i, item in enumerate(items):
        k = f"{t.key(key)}[{i}]"
        if not isinstance(item, str):
            raise t.ctx.error(WrongTypeError, k, f"expected a string, got {type_name(item)}")
        if choices is not None and item not in choices:
            raise t.ctx.error(InvalidValueError, k, f"{item!r} is not one of "
                              f"{', '.join(map(repr, choices))}{suggestion(item, choices)}")
    if len(set(items)) != len(items):
        raise t.error(InvalidValueError, key, "an entry is listed twice")
    return items


def _seeds(t: Table) -> list[int | None]:
    if not t.has("seeds"):
        return [None]
    items = t.array("seeds")
    if not items or len(set(map(repr, items))) != len(items):
        raise t.error(InvalidValueError, "seeds", "expected a non-empty array of distinct seeds")
    for i, s in enumerate(items):
        if isinstance(s, bool) or not isinstance(s, int) or s < 1:
            raise t.ctx.error(WrongTypeError if not isinstance(s, int) else InvalidValueError,
                              f"{t.key('seeds')}[{i}]", f"expected an integer ≥ 1, got "
                              f"{type_name(s)}")
    return list(items)


def _variants(t: Table) -> list[tuple[str, dict[str, Any]] | None]:
    if not t.has("variant"):
        return [None]
    raw = t.array("variant")
    out: list[tuple[str, dict[str, Any]] | None] = []
    names: set[str] = set()
    for i, item in enumerate(raw):
        key = f"{t.key('variant')}[{i}]"
        if not isinstance(item, dict):
            raise t.ctx.error(WrongTypeError, key, f"expected a table, got {type_name(item)}")
        v = Table(item, key, t.ctx, ("name", *SECTIONS))
        name = v.string("name", pattern=NAME_PATTERN, hint="letters, digits, '.', '_' or '-'")
        if name in names:
            raise v.error(InvalidValueError, "name", f"variant {name!r} is defined twice")
        names.add(name)
        for dotted in SET_BY_CAMPAIGN:
            if _has(item, dotted):
                raise t.ctx.error(InvalidValueError, f"{key}.{dotted}",
                                  "set by the campaign for each run; a variant cannot change it")
        out.append((name, {k: val for k, val in item.items() if k != "name"}))
    if not out:
        raise t.error(InvalidValueError, "variant", "expected at least one [[campaign.variant]]")
    return out


def _robot(ref: str, base_dir: Path | None) -> tuple[str, str, str]:
    """(kind, reference, label) of a campaign robot entry."""
    if "/" in ref or ref.endswith(".toml"):
        path = os.path.normpath(base_dir / ref) if base_dir and not os.path.isabs(ref) else ref
        return "path", path, re.sub(r"[^A-Za-z0-9._-]", "_", Path(ref).stem) or "robot"
    return "id", ref, ref


def _locator(ctx: Context, variant: int | None, override: Mapping[str, Any]) -> Context:
    def locate(key: str) -> int | None:
        if variant is not None and _has(override, key.split("[")[0]):
            return ctx.locate(f"campaign.variant[{variant}].{key}")
        return ctx.locate(key)

    return Context(ctx.source, locate)


def expand(data: Mapping[str, Any], ctx: Context, base_dir: Path | None = None) -> list[Run]:
    """Every run of a parsed campaign document.

    Raises:
        ExperimentError: an invalid campaign table, or an invalid run (the message
            names the run).
    """
    doc = Table(data, "", ctx, ("campaign", *SECTIONS))
    c = doc.table("campaign", ("name", "robots", "tasks", "seeds", "variant"), required=True)
    name = c.string("name", pattern=NAME_PATTERN, hint="letters, digits, '.', '_' or '-'")
    robots = [_robot(r, base_dir) for r in _strings(c, "robots")]
    tasks = _strings(c, "tasks", choices=TASKS)
    seeds, variants = _seeds(c), _variants(c)
    base = {k: v for k, v in data.items() if k != "campaign"}
    for dotted in SET_BY_CAMPAIGN:
        if _has(base, dotted):
            raise ctx.error(InvalidValueError, dotted, "set by the campaign for each run "
                            "(campaign.robots, campaign.tasks); remove it")
    runs: list[Run] = []
    seen: dict[str, str] = {}
    for ri, (kind, ref, label) in enumerate(robots):
        for task_name in tasks:
            for vi, variant in enumerate(variants):
                for seed in seeds:
                    parts = [name, label, task_name]
                    parts += [variant[0]] if variant else []
                    parts += [f"s{seed}"] if seed is not None else []
                    run = "-".join(parts)
                    if run in seen:
                        raise c.error(InvalidValueError, "robots", f"robots {seen[run]!r} and "
                                      f"{ref!r} give the same run name {run!r}")
                    seen[run] = ref
                    override = variant[1] if variant else {}
                    fields: dict[str, Any] = {"experiment": {"name": run}, "robot": {kind: ref},
                                              "task": {"name": task_name}}
                    if seed is not None:
                        fields["experiment"]["seed"] = seed
                    doc_run = merge(merge(base, override), fields)
                    run_ctx = _locator(ctx, vi if variant else None, override)
                    try:
                        exp = parse_mapping(doc_run, run_ctx, None)
                    except ExperimentError as e:
                        raise type(e)(e.source, e.key, f"{e.reason} (in run {run})",
                                      e.line) from None
                    runs.append(Run(exp, run_ctx, f"{c.key('robots')}[{ri}]"))
    return runs


def is_campaign(data: Mapping[str, Any]) -> bool:
    """Whether a parsed document is a campaign (it has a ``[campaign]`` section)."""
    return "campaign" in data


def parse_runs(text: str, source: str = "<experiment>", base_dir: Path | None = None) -> list[Run]:
    """The runs of an experiment file (one) or of a campaign file (several).

    Raises:
        ExperimentError: invalid TOML, campaign or experiment.
    """
    data = parse_toml(text, source)
    ctx = Context(source, Locator(text))
    if is_campaign(data):
        return expand(data, ctx, base_dir)
    exp = parse_mapping(data, ctx, base_dir)
    return [Run(exp, ctx, f"robot.{exp.robot.kind}")]


def load_runs(path: str | Path) -> list[Run]:
    """Read an experiment or campaign file (relative robot paths from its directory).

    Raises:
        ExperimentError: unreadable file, invalid TOML, campaign or experiment.
    """
    return parse_runs(read_text(path), str(path), Path(path).parent)
