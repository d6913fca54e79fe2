"""``legbots components``: list, show and export library components."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from components import REGISTRY
from legbots_core.component import lookup
from legbots_core.geometry import mesh as meshing
from legbots_core.geometry.export import export_mesh
from legbots_core.solid import CompiledBuild, CompileSettings, compile_component
from services.cli.common import console, parse_assignments, user_errors

app = typer.Typer(help="Browse and export the parametric component library.",
                  no_args_is_help=True)

SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Parameter override NAME=VALUE.")]
PitchOpt = Annotated[float, typer.Option("--pitch", help="Voxel pitch, mm.")]


@app.command("list")
@user_errors
def list_components() -> None:
    """List every registered component with its parameters."""
    t = Table("component", escape("parameters (default [min..max] unit)"), "description")
    for name in sorted(REGISTRY):
        c = REGISTRY[name]
        params = ", ".join(f"{p.name}={p.default:g} [{p.min:g}..{p.max:g}] {p.unit}"
                           for p in c.params) or "—"
        t.add_row(name, escape(params), escape(c.doc))
    console.print(t)


def _summary(cb: CompiledBuild) -> dict[str, Any]:
    total = cb.mass
    moments, axes = total.principal()
    return {
        "component": cb.build.component,
        "params": dict(cb.build.params),
        "solids": [{
            "name": s.name, "kind": s.kind, "mass_g": s.mass.mass_kg * 1e3,
            "volume_mm3": s.mass.volume_m3 * 1e9, "voxels": s.grid.count,
            "voxel_volume_mm3": s.grid.volume_mm3, "collision_shapes": len(s.collisions),
            "com_mm": (s.mass.com * 1e3).tolist(),
        } for s in cb.solids],
        "anchors": [{
            "name": a.name, "kind": a.kind, "gender": a.gender, "connector": a.connector,
            "position_mm": a.position_mm.tolist(), "axis": a.frame[:3, 2].tolist(),
        } for a in cb.build.markers()],
        "mass_g": total.mass_kg * 1e3,
        "com_mm": (total.com * 1e3).tolist(),
        "inertia_kgmm2": (total.inertia * 1e6).tolist(),
        "principal_moments_kgmm2": (moments * 1e6).tolist(),
        "principal_axes": axes.T.tolist(),
    }


def _fmt(v: list[float]) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"


@app.command("show")
@user_errors
def show(name: Annotated[str, typer.Argument(help="Component name.")],
         set_: SetOpt = None, pitch: PitchOpt = 1.0,
         as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
         ) -> None:
    """Parameters with ranges, parts, models, anchors and mass properties of a component."""
    comp = lookup(REGISTRY, name)
    cb = compile_component(comp, parse_assignments(set_), CompileSettings(voxel_pitch_mm=pitch))
    info = _summary(cb)
    if as_json:
        typer.echo(json.dumps(info, indent=2))
        return
    console.print(f"[bold]{comp.name}[/] — {comp.doc}")
    t = Table("parameter", "value", "default", "min", "max", "unit", "meaning")
    for p in comp.params:
        t.add_row(p.name, f"{cb.build.params[p.name]:g}", f"{p.default:g}", f"{p.min:g}",
                  f"{p.max:g}", p.unit, p.doc)
    if comp.params:
        console.print(t)
    t = Table("solid", "kind", "mass g", "volume mm³", "voxels", "COM mm", "collision shapes")
    for s in info["solids"]:
        t.add_row(s["name"], s["kind"], f"{s['mass_g']:.3f}", f"{s['volume_mm3']:.1f}",
                  str(s["voxels"]), _fmt(s["com_mm"]), str(s["collision_shapes"]))
    console.print(t)
    t = Table("marker", "name", "gender", "connector", "position mm", "axis")
    for a in info["anchors"]:
        t.add_row(a["kind"], a["name"], a["gender"] or "", a["connector"] or "",
                  _fmt(a["position_mm"]), _fmt(a["axis"]))
    console.print(t)
    console.print(f"total mass {info['mass_g']:.3f} g, COM {_fmt(info['com_mm'])} mm, "
                  f"principal moments {_fmt(info['principal_moments_kgmm2'])} kg·mm² "
                  f"(voxel pitch {pitch:g} mm)", highlight=False)


@app.command("export")
@user_errors
def export(name: Annotated[str, typer.Argument(help="Component name.")],
           out: Annotated[Path, typer.Option("--out", help="Output file, .stl or .3mf.")],
           set_: SetOpt = None,
           part: Annotated[str | None, typer.Option(
               "--part", help="Export only this solid (default: the whole assembly).")] = None,
           ) -> None:
    """Write a component (its whole assembly, or one part) as STL or 3MF."""
    comp = lookup(REGISTRY, name)
    build = comp.build(parse_assignments(set_))
    if part is None:
        node = build.assembly()
    else:
        names = [s.name for s in build.solids]
        if part not in names:
            from legbots_core.errors import ComponentError

            raise ComponentError(comp.name, f"no solid '{part}' (solids: {', '.join(names)})")
        node = next(s.shape for s in build.solids if s.name == part)
    m = meshing.evaluate(node)
    path = export_mesh(m, out)
    console.print(f"wrote {path} ({len(m.faces)} triangles, {m.volume_mm3:.1f} mm³, "
                  f"bounds {_fmt(np.round(m.bounds_mm[0], 2).tolist())}–"
                  f"{_fmt(np.round(m.bounds_mm[1], 2).tolist())} mm)", highlight=False)
