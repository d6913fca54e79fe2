"""URDF export of a compiled robot.

- Inertials are written in principal axes: the origin is the COM and its
  ``rpy`` the principal frame, the tensor diagonal (PyBullet drops off-diagonal
  terms silently and zeroes a tensor that breaks the triangle inequality, so
  every tensor is validated first; docs/ecosystem.md §6).
- Collisions are the retracted pure shapes, visuals the solids' meshes
  (exported STL, mm, scaled by 0.001).
- Joints are revolute about the joint frame's +Z with the file's range and the
  servo's effort and velocity.

Load in PyBullet with ``URDF_USE_INERTIA_FROM_FILE`` (without it PyBullet
recomputes the inertia from the collision shapes).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from legbots_core.errors import LegbotsError
from legbots_core.geometry.collision import CollisionShape
from legbots_core.geometry.export import export_mesh
from legbots_core.robot.model import CompiledRobot, Link, matrix

MESH_DIR = "meshes"


class UrdfError(LegbotsError):
    """A compiled robot cannot be written as a valid URDF (an unphysical inertia)."""


def quoteattr(text: str) -> str:
    """``text`` as a double-quoted XML attribute value."""
    return '"' + (text.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
                  .replace(">", "&gt;")) + '"'


def _f(v: float) -> str:
    return format(float(v), ".17g")


def _vec(v: NDArray[np.float64] | tuple[float, ...]) -> str:
    return " ".join(_f(x) for x in v)


def rpy(rot: NDArray[np.float64]) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw of a rotation matrix: R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    r = np.asarray(rot, dtype=np.float64)
    cp = math.hypot(r[0, 0], r[1, 0])
    pitch = math.atan2(-r[2, 0], cp)
    if cp > 1e-12:
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
    return 0.0, pitch, math.atan2(-r[0, 1], r[1, 1])


def _origin(pose_mm: NDArray[np.float64]) -> str:
    return (f'<origin xyz="{_vec(pose_mm[:3, 3] * 1e-3)}" '
            f'rpy="{_vec(rpy(pose_mm[:3, :3]))}"/>')


def _geometry(shape: CollisionShape) -> str:
    a, b, _ = (x * 1e-3 for x in shape.size_mm)
    if shape.kind == "box":
        return f'<box size="{_vec(tuple(x * 1e-3 for x in shape.size_mm))}"/>'
    if shape.kind == "cylinder":
        return f'<cylinder radius="{_f(a)}" length="{_f(b)}"/>'
    return f'<sphere radius="{_f(a)}"/>'


def _inertial(link: Link) -> str:
    mp = link.mass
    if not mp.is_physical():
        raise UrdfError(f"link {link.name!r}: inertia tensor is not physical (mass "
                        f"{mp.mass_kg:g} kg, moments {np.linalg.eigvalsh(mp.inertia)})")
    moments, axes = mp.principal()
    pose = np.eye(4)
    pose[:3, :3] = axes
    pose[:3, 3] = mp.com * 1e3
    return (f"    <inertial>\n      {_origin(pose)}\n"
            f'      <mass value="{_f(mp.mass_kg)}"/>\n'
            f'      <inertia ixx="{_f(moments[0])}" ixy="0" ixz="0" iyy="{_f(moments[1])}" '
            f'iyz="0" izz="{_f(moments[2])}"/>\n    </inertial>\n')


def to_urdf(robot: CompiledRobot, mesh_dir: str = MESH_DIR) -> str:
    """The robot as URDF text; visual meshes referenced as ``<mesh_dir>/<key>.stl``.

    Raises:
        UrdfError: a link's inertia tensor is not physical.
    """
    out = [f'<?xml version="1.0"?>\n<robot name={quoteattr(robot.name)}>\n']
    for link in robot.links:
        out.append(f"  <link name={quoteattr(link.name)}>\n")
        out.append(_inertial(link))
        for v in link.visuals:
            fn = quoteattr(f"{mesh_dir}/{v.mesh}.stl")
            out.append(f"    <visual>\n      {_origin(matrix(v.pose_mm))}\n      <geometry>"
                       f'<mesh filename={fn} scale="0.001 0.001 0.001"/></geometry>\n'
                       "    </visual>\n")
        for s in link.collisions:
            out.append(f"    <collision>\n      {_origin(s.matrix)}\n"
                       f"      <geometry>{_geometry(s)}</geometry>\n    </collision>\n")
        out.append("  </link>\n")
    for j in robot.joints:
        out.append(
            f'  <joint name={quoteattr(j.name)} type="revolute">\n'
            f"    <parent link={quoteattr(robot.links[j.parent].name)}/>\n"
            f"    <child link={quoteattr(robot.links[j.child].name)}/>\n"
            f"    {_origin(matrix(j.origin_mm))}\n"
            f'    <axis xyz="{_vec(j.axis)}"/>\n'
            f'    <limit lower="{_f(j.lower_rad)}" upper="{_f(j.upper_rad)}" '
            f'effort="{_f(j.effort_nm)}" velocity="{_f(j.velocity_rad_s)}"/>\n'
            "  </joint>\n")
    out.append("</robot>\n")
    return "".join(out)


def write_urdf(robot: CompiledRobot, out_dir: str | Path, name: str | None = None) -> Path:
    """Write ``<name>.urdf`` and its visual meshes (``meshes/*.stl``) under ``out_dir``.

    Returns:
        The URDF path.

    Raises:
        UrdfError: a link's inertia tensor is not physical.
    """
    d = Path(out_dir)
    text = to_urdf(robot)
    used = {v.mesh for link in robot.links for v in link.visuals}
    for key in sorted(used):
        export_mesh(robot.meshes[key], d / MESH_DIR / f"{key}.stl")
    path = d / f"{name or robot.name}.urdf"
    path.write_text(text, encoding="utf-8")
    return path
