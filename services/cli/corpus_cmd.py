"""``legbots corpus``: list, show, export and check the robots of the corpus (or any robot file)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from components import corpus
from legbots_core.inputs import check_pitch
from legbots_core.robot import CompiledRobot, RobotSpec
from legbots_core.robot.export import export_robot
from legbots_core.sim.selfcheck import CHECK_PITCH_MM, FIX_HINT, POSES, self_check
from legbots_core.solid import CompileSettings
from services.cli.common import console, parse_assignments, user_errors

FOUND = 1
"""Exit status of ``corpus check`` when links interpenetrate (2 stays for bad input)."""

app = typer.Typer(help="Browse and export the 22-robot corpus (or any robot file).",
                  no_args_is_help=True)

RobotArg = Annotated[str, typer.Argument(help="Corpus id (r01) or path to a robot file.")]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", help="Robot parameter override NAME=VALUE.")]
PitchOpt = Annotated[float, typer.Option("--pitch", help="Voxel pitch, mm.")]


def _params(spec: RobotSpec) -> str:
    return ", ".join(f"{p.name}={p.default:g} [{p.min:g}..{p.max:g}] {p.unit}"
                     for p in spec.params) or "—"


@app.command("list")
@user_errors
def list_robots() -> None:
    """Every corpus robot: legs, motors and morphology parameters with ranges."""
    t = Table("id", "legs", "motors", escape("morphology (default [min..max] unit)"), "description")
    for rid in corpus.ids():
        spec = corpus.load(rid)
        legs, motors = corpus.counts(spec)
        t.add_row(rid, str(legs), str(motors), escape(_params(spec)), escape(spec.doc))
    console.print(t)


def _tree(spec: RobotSpec, robot: CompiledRobot) -> Table:
    t = Table("node", "component", "parameters", "attached to", "range (deg)")
    for n in spec.nodes:
        link = robot.links[robot.link_index(n.id)]
        params = ", ".join(f"{k}={v:g}" for k, v in link.params.items())
        att = "—" if n.parent is None else f"{n.parent}.{n.parent_anchor} ← {n.anchor}"
        if n.parent is not None and (n.zero_deg or n.offset_deg):
            att += f" (zero {n.zero_deg:g}°, offset {n.offset_deg:g}°)"
        rng = "—" if n.parent is None else f"[{n.range_deg[0]:g}, {n.range_deg[1]:g}]"
        t.add_row(n.id, n.component, escape(params), att, rng)
    return t


@app.command("show")
@user_errors
def show(robot: RobotArg, set_: SetOpt = None, pitch: PitchOpt = 1.0) -> None:
    """Tree, per-link and total mass, leg order and joint ranges of a robot."""
    settings = CompileSettings(voxel_pitch_mm=check_pitch(pitch))
    spec = corpus.load(robot)
    r = corpus.compile(spec, parse_assignments(set_), settings)
    console.print(f"[bold]{escape(spec.name)}[/] — {escape(spec.doc)}")
    t = Table("parameter", "value", "default", "min", "max", "unit")
    for p in spec.params:
        t.add_row(p.name, f"{r.params[p.name]:g}", f"{p.default:g}", f"{p.min:g}", f"{p.max:g}",
                  p.unit)
    if spec.params:
        console.print(t)
    console.print(_tree(spec, r))
    t = Table("link", "mass g", "COM mm", "collision shapes", "solids")
    for link in r.links:
        com = ", ".join(f"{x * 1e3:.1f}" for x in link.mass.com)
        t.add_row(link.name, f"{link.mass.mass_kg * 1e3:.2f}", f"({com})",
                  str(len(link.collisions)), str(len(link.visuals)))
    console.print(t)
    tips = r.tip_positions()
    t = Table("leg", "angle deg", "tip at zero pose mm", "joints (base → tip)")
    for k, leg in enumerate(r.legs, start=1):
        pos = ", ".join(f"{x:.1f}" for x in tips[leg.tip])
        t.add_row(str(k), f"{math.degrees(leg.angle_rad):.1f}", f"({pos})",
                  ", ".join(r.joints[j].name for j in leg.joints))
    console.print(t)
    t = Table("joint", "parent", "child", "lower rad", "upper rad", "effort N·m", "velocity rad/s")
    for j in r.joints:
        t.add_row(j.name, r.links[j.parent].name, r.links[j.child].name, f"{j.lower_rad:.3f}",
                  f"{j.upper_rad:.3f}", f"{j.effort_nm:g}", f"{j.velocity_rad_s:.3f}")
    console.print(t)
    console.print(f"total mass {r.mass_kg * 1e3:.2f} g, {len(r.links)} links, "
                  f"{len(r.joints)} motors, {len(r.legs)} legs (voxel pitch {pitch:g} mm)",
                  highlight=False)


@app.command("export")
@user_errors
def export(robot: RobotArg,
           out: Annotated[Path, typer.Option("--out", help="Output directory.")],
           set_: SetOpt = None, pitch: PitchOpt = 1.0) -> None:
    """STL per printable part, a bill of materials, the whole-robot mesh and the URDF."""
    settings = CompileSettings(voxel_pitch_mm=check_pitch(pitch))
    spec = corpus.load(robot)
    r = corpus.compile(spec, parse_assignments(set_), settings)
    res = export_robot(r, out)
    t = Table("kind", "item", "count", "unit mass g", "file")
    for ln in res.lines:
        t.add_row(ln.kind, escape(ln.item if ln.kind == "model" else ln.description),
                  str(ln.count), f"{ln.unit_mass_g:.2f}", ln.file)
    console.print(t)
    console.print(f"wrote {len(res.parts)} part STL files, {res.bom}, {res.mesh}, {res.urdf}",
                  highlight=False)


@app.command("check")
@user_errors
def check(
    robots: Annotated[list[str] | None, typer.Argument(
        help="Corpus ids or robot files (default: the whole corpus).", show_default=False)] = None,
    set_: SetOpt = None,
) -> None:
    """Interpenetrating link pairs in the simulation's own world, with their depth.

    Builds the world an evaluation builds, at the zero pose (where an episode starts)
    and at the posture (the controller's first targets with the robot's default gait),
    and lists every pair of links the simulation collides whose shapes overlap.
    Exits with status 1 if any robot has one, 2 on bad input.
    """
    values = parse_assignments(set_)
    bad = 0
    t = Table("robot", "pose", "links", "depth mm")
    for name in robots or corpus.ids():
        spec = corpus.load(name)
        r = corpus.compile(spec, values, CompileSettings(voxel_pitch_mm=CHECK_PITCH_MM))
        res = self_check(r, spec.gait)
        if res.ok:
            t.add_row(spec.name, ", ".join(POSES), "none", "—")
        for o in res.overlaps:
            t.add_row(spec.name, o.pose, f"{o.link_a} / {o.link_b}", f"{o.depth_mm:.1f}")
        bad += not res.ok
    console.print(t)
    total = len(robots or corpus.ids())
    console.print(f"{bad} of {total} robots with interpenetrating links", highlight=False)
    if bad:
        console.print(f"to fix: {FIX_HINT}", highlight=False)
    if bad:
        raise typer.Exit(FOUND)
