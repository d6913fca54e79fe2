"""Voxelization + mass properties against the manifold3d mesh build of the same part.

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
    """The ECOSYSTEM part: 60×40×30 box, two vertical r5 holes, one horizontal r4 hole."""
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
            def vox(m: mesh.Mesh = m, pitch: float = pitch) -> None:
                massprops.from_voxels(voxel.voxelize(m, pitch), density_kg_m3=1250.0)

            t = timeit(vox)
            rows.append({"part": name, "pitch_mm": pitch, "triangles": len(m.faces),
                         "mesh_build_ms": build["best_ms"], "voxel_massprops_ms": t["best_ms"],
                         "ratio_voxel_to_mesh": t["best_ms"] / build["best_ms"]})
    print(f"{'part':16} {'pitch':>5} {'tris':>6} {'mesh ms':>8} {'voxel+mp ms':>12} {'ratio':>6}")
    for r in rows:
        print(f"{r['part']:16} {r['pitch_mm']:5.1f} {r['triangles']:6d} {r['mesh_build_ms']:8.2f} "
              f"{r['voxel_massprops_ms']:12.2f} {r['ratio_voxel_to_mesh']:6.2f}")
    figures = {"rows": rows}
    write(out_dir, "voxel", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
