"""Mesh export (STL, 3MF) through trimesh, in millimetres.

trimesh's 3MF writer needs ``networkx`` (a declared dependency) and records
``unit="millimeter"``. Meshes are written as evaluated; nothing is repaired.

trimesh is imported when a mesh is first exported, not with this module: with scipy and
networkx it is about 0.8 s of CPU, and the processes that import this module without
exporting anything (every evaluator, through the robot record's URDF writer, and commands
such as ``legbots runs``) would pay it at every start (docs/sim-speed.md, End to end).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from legbots_core.errors import LegbotsError
from legbots_core.geometry.mesh import Mesh

if TYPE_CHECKING:
    import trimesh

FORMATS = {".stl": "stl", ".3mf": "3mf"}


def to_trimesh(mesh: Mesh) -> trimesh.Trimesh:
    """The mesh as a ``trimesh.Trimesh`` (no processing, vertex order kept)."""
    import trimesh  # see the module docstring

    return trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=False)


def export_mesh(mesh: Mesh, path: str | Path) -> Path:
    """Write ``mesh`` to ``path``; the suffix (``.stl`` or ``.3mf``) picks the format.

    Raises:
        LegbotsError: unknown suffix.
    """
    p = Path(path)
    fmt = FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise LegbotsError(f"{p}: unknown mesh format {p.suffix!r} (use .stl or .3mf)")
    p.parent.mkdir(parents=True, exist_ok=True)
    data = to_trimesh(mesh).export(file_type=fmt)
    if not isinstance(data, bytes | str):
        raise LegbotsError(f"{p}: trimesh returned no {fmt} payload")
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p
