"""Voxelization + mass properties against the manifold3d mesh build of the same part.

Two mass-property paths are timed: centre-sampled voxels (the paper's method)
and column integration (8 rays per voxel column, exact along Z; what
legbots_core.solid.compile_solid uses), plus the occupancy grid alone.

Issue [foundation]: the XL-320 model and a 60×40×30 mm part with holes, at
1 mm and 0.5 mm pitch. Both sides are timed in the same process, side by side;
the ratio (voxels / mesh build) is the figure to quote, target ≤ 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from components import xl320
from legbots_core.geometry import csg, massprops, mesh, voxel
from tests.benchmarks.common import timeit, write


def holed_part() -> csg.Node:
    """The docs/ecosystem.md part: 60×40×30 box, two vertical r5 holes, one horizontal r4 hole."""
    hz = csg.Cylinder(5, 40)
    hx = csg.Cylinder(4, 80).rotate((0, 90, 0))
    return csg.Box((60, 40, 30)) - hz.translate((-15, 0, 0)) - hz.translate((15, 0, 0)) - hx


def main(out_dir: Path) -> dict[str, Any]:
    cases = {"xl320_body": xl320.body_shape(), "holed_60x40x30": holed_part()}
    rows = []
    for name, node in cases.items():
        m = mesh.evaluate(node)
        build = timeit(lambda node=node: mesh.evaluate(node))
        for pitch in (1.0, 0.5):
            def grid(m: mesh.Mesh = m, pitch: float = pitch) -> None:
                voxel.voxelize(m, pitch)

            def centres(m: mesh.Mesh = m, pitch: float = pitch) -> None:
                massprops.from_voxels(voxel.voxelize(m, pitch), density_kg_m3=1250.0)

            def columns(m: mesh.Mesh = m, pitch: float = pitch) -> None:
                massprops.from_columns(voxel.column_moments(m, pitch), density_kg_m3=1250.0)

            tg, tc, tk = timeit(grid), timeit(centres), timeit(columns)
            rows.append({"part": name, "pitch_mm": pitch, "triangles": len(m.faces),
                         "mesh_build_ms": build["best_ms"], "grid_ms": tg["best_ms"],
                         "centre_massprops_ms": tc["best_ms"],
                         "column_massprops_ms": tk["best_ms"],
                         "compile_ms": tg["best_ms"] + tk["best_ms"],
                         "ratio_centres_to_mesh": tc["best_ms"] / build["best_ms"],
                         "ratio_compile_to_mesh": (tg["best_ms"] + tk["best_ms"])
                         / build["best_ms"]})
    print(f"{'part':16} {'pitch':>5} {'tris':>5} {'mesh':>7} {'grid':>7} {'centre mp':>9} "
          f"{'column mp':>9} {'grid+col / mesh':>15} {'centres / mesh':>14}")
    for r in rows:
        print(f"{r['part']:16} {r['pitch_mm']:5.1f} {r['triangles']:5d} "
              f"{r['mesh_build_ms']:7.2f} {r['grid_ms']:7.2f} {r['centre_massprops_ms']:9.2f} "
              f"{r['column_massprops_ms']:9.2f} {r['ratio_compile_to_mesh']:15.2f} "
              f"{r['ratio_centres_to_mesh']:14.2f}")
    print("(ms; 'centre mp' = voxelize + centre-sampled mass properties, the paper's method; "
          "'column mp' = 8 rays per column integrated along Z, what the compiler uses)")
    figures = {"rows": rows}
    write(out_dir, "voxel", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
