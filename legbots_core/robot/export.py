"""Exports of a compiled robot: printable parts, bill of materials, whole mesh, URDF.

Everything comes from the same compiled solids: one STL per distinct printed
part (the bill of materials counts the copies), the bought items grouped by
SKU, the whole robot at its zero pose as one mesh (a disjoint union of the
solids' shells, no boolean), and the URDF with its visual meshes.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from legbots_core.geometry.export import export_mesh
from legbots_core.geometry.mesh import Mesh
from legbots_core.robot.model import CompiledRobot, matrix
from legbots_core.robot.urdf import write_urdf


@dataclass(frozen=True)
class BomLine:
    """One line of the bill of materials.

    Attributes:
        kind: ``"part"`` (print it) or ``"model"`` (buy it).
        item: the printed part's mesh key, or the SKU of a bought item.
        description: ``component/solid`` names.
        count: copies in the robot.
        unit_mass_g: mass of one copy, g.
        file: the part's STL file name (parts only).
    """

    kind: str
    item: str
    description: str
    count: int
    unit_mass_g: float
    file: str = ""


def bill_of_materials(robot: CompiledRobot) -> list[BomLine]:
    """Printed parts by distinct mesh, then bought items by SKU."""
    parts: dict[str, list[str]] = {}
    models: dict[str, list[str]] = {}
    mass: dict[str, float] = {}
    for link in robot.links:
        for v in link.visuals:
            key = v.mesh if v.kind == "part" else (v.sku or v.name)
            (parts if v.kind == "part" else models).setdefault(key, []).append(v.name)
            mass[key] = v.mass_kg
    lines = [BomLine("part", k, names[0], len(names), mass[k] * 1e3, f"{k}.stl")
             for k, names in sorted(parts.items())]
    lines += [BomLine("model", k, ", ".join(sorted(set(names))), len(names), mass[k] * 1e3)
              for k, names in sorted(models.items())]
    return lines


def whole_mesh(robot: CompiledRobot, q: NDArray[np.float64] | None = None) -> Mesh:
    """Every solid placed at joint positions ``q`` (zeros by default) as one mesh, mm."""
    poses = robot.link_poses(q)
    return Mesh.concatenate([
        robot.meshes[v.mesh].transformed(poses[i] @ matrix(v.pose_mm))
        for i, link in enumerate(robot.links) for v in link.visuals])


def write_bom(lines: Sequence[BomLine], path: Path) -> Path:
    """Write the bill of materials as CSV."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["kind", "item", "description", "count", "unit_mass_g", "file"])
        for ln in lines:
            w.writerow([ln.kind, ln.item, ln.description, ln.count, f"{ln.unit_mass_g:.3f}",
                        ln.file])
    return path


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_robot` wrote.

    Attributes:
        parts: STL of each distinct printed part.
        bom: the bill of materials CSV.
        mesh: the whole robot's STL.
        urdf: the URDF (its meshes under ``meshes/`` beside it).
        lines: the bill of materials.
    """

    parts: tuple[Path, ...]
    bom: Path
    mesh: Path
    urdf: Path
    lines: tuple[BomLine, ...]


def export_robot(robot: CompiledRobot, out_dir: str | Path) -> ExportResult:
    """Write ``parts/*.stl``, ``bom.csv``, ``<name>.stl``, ``urdf/<name>.urdf`` in ``out_dir``.

    Raises:
        UrdfError: a link's inertia tensor is not physical.
    """
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    lines = bill_of_materials(robot)
    parts = tuple(export_mesh(robot.meshes[ln.item], d / "parts" / ln.file)
                  for ln in lines if ln.kind == "part")
    bom = write_bom(lines, d / "bom.csv")
    mesh = export_mesh(whole_mesh(robot), d / f"{robot.name}.stl")
    urdf = write_urdf(robot, d / "urdf")
    return ExportResult(parts, bom, mesh, urdf, tuple(lines))
