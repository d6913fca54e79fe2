"""The compiled robot: plain frozen data (no simulator objects).

Frames: every link has its own frame; the base link's frame is the root
component's frame (the robot faces +X, +Z up). A child link's frame is its
joint's frame: origin on the joint axis, local +Z the axis. Poses are rigid
4×4 matrices flattened row-major to 16 floats, translations in **mm**; mass
properties are SI (kg, m, kg·m²), each in its link's frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from legbots_core.geometry import transforms as tf
from legbots_core.geometry.collision import CollisionShape
from legbots_core.geometry.massprops import MassProperties
from legbots_core.geometry.mesh import Mesh

TAU_MAX_NM = 0.5
"""XL-320 stall torque (docs/facts.md, Servo model), N·m."""
OMEGA_MAX_RAD_S = 4.0 * np.pi
"""XL-320 no-load speed (docs/facts.md, Servo model), rad/s."""
IK_MARGIN_RAD = 0.05
"""The IK keeps joint angles this far inside their ranges (docs/facts.md, Servo model)."""

Pose16 = tuple[float, ...]


def pose16(m: NDArray[np.float64]) -> Pose16:
    """A (4, 4) pose as 16 floats."""
    return tuple(float(v) for v in np.asarray(m, dtype=np.float64).reshape(16))


def matrix(p: Pose16) -> NDArray[np.float64]:
    """16 floats as a (4, 4) pose."""
    return np.array(p, dtype=np.float64).reshape(4, 4)


@dataclass(frozen=True)
class Visual:
    """One compiled solid placed in a link.

    Attributes:
        mesh: key of the mesh in :attr:`CompiledRobot.meshes` (mm, in its solid's frame:
            the component frame for a printed part, the model's own frame for a bought
            model).
        pose_mm: mesh frame -> link frame.
        kind: ``"part"`` (printed) or ``"model"`` (bought).
        name: ``component/solid``.
        sku: what to buy, for models.
        mass_kg: the solid's mass.
    """

    mesh: str
    pose_mm: Pose16
    kind: str
    name: str
    sku: str
    mass_kg: float


@dataclass(frozen=True)
class Link:
    """One rigid body: a component instance and the solids that move with it.

    Attributes:
        name: the node id.
        component: the component's registry name.
        params: its quantized parameter values.
        component_pose_mm: component frame -> link frame.
        mass: combined voxel mass properties, link frame, SI.
        collisions: retracted pure shapes, link frame, mm.
        visuals: the solids, for meshes and the bill of materials.
    """

    name: str
    component: str
    params: Mapping[str, float]
    component_pose_mm: Pose16
    mass: MassProperties
    collisions: tuple[CollisionShape, ...]
    visuals: tuple[Visual, ...]


@dataclass(frozen=True)
class Joint:
    """A revolute joint driven by one XL-320.

    Attributes:
        name: ``<child link>_joint``.
        parent: parent link index.
        child: child link index.
        origin_mm: joint frame at position 0 in the parent link frame (zero and
            offset included); the child link frame is this frame turned by the
            joint position about its local +Z.
        lower_rad: lower position limit, rad.
        upper_rad: upper position limit, rad.
        effort_nm: maximum torque, N·m.
        velocity_rad_s: maximum speed, rad/s.
    """

    name: str
    parent: int
    child: int
    origin_mm: Pose16
    lower_rad: float
    upper_rad: float
    effort_nm: float = TAU_MAX_NM
    velocity_rad_s: float = OMEGA_MAX_RAD_S

    @property
    def axis(self) -> tuple[float, float, float]:
        """Joint axis in the joint (and child link) frame."""
        return (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Tip:
    """A foot tip.

    Attributes:
        link: index of the link carrying it.
        position_mm: (3,) position in that link's frame.
    """

    link: int
    position_mm: tuple[float, float, float]


@dataclass(frozen=True)
class Leg:
    """A leg: the joints from the base to one tip.

    Attributes:
        tip: index in :attr:`CompiledRobot.tips`.
        joints: joint indices from the base to the tip.
        angle_rad: atan2(y, x) of the tip at the zero pose, in (0, 2π].
    """

    tip: int
    joints: tuple[int, ...]
    angle_rad: float


@dataclass(frozen=True, eq=False)
class CompiledRobot:
    """A robot compiled at one set of parameter values.

    Attributes:
        name: robot name.
        params: quantized robot parameter values.
        voxel_pitch_mm: voxel edge used for the mass properties.
        links: link 0 is the base; parents come before children.
        joints: joint k's child is link k + 1.
        tips: every foot tip.
        legs: ordered counter-clockwise around +Z from +X (front-left first).
        meshes: mesh key -> mesh in its solid's frame (mm), shared by links (one mesh
            for every servo).
    """

    name: str
    params: Mapping[str, float]
    voxel_pitch_mm: float
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    tips: tuple[Tip, ...]
    legs: tuple[Leg, ...]
    meshes: Mapping[str, Mesh]

    @property
    def mass_kg(self) -> float:
        """Total mass, kg."""
        return sum(link.mass.mass_kg for link in self.links)

    def link_index(self, name: str) -> int:
        """Index of the link called ``name`` (KeyError if absent)."""
        for i, link in enumerate(self.links):
            if link.name == name:
                return i
        raise KeyError(name)

    def link_poses(self, q: NDArray[np.float64] | None = None) -> list[NDArray[np.float64]]:
        """(4, 4) pose of every link frame in the base frame (mm) at joint positions ``q``.

        Args:
            q: (n_joints,) positions in rad, zeros by default.
        """
        qs = np.zeros(len(self.joints)) if q is None else np.asarray(q, dtype=np.float64)
        poses = [np.eye(4)]
        for k, j in enumerate(self.joints):
            c, s = np.cos(qs[k]), np.sin(qs[k])
            rz = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
            poses.append(tf.mul(tf.mul(poses[j.parent], matrix(j.origin_mm)), rz))
        return poses

    def tip_positions(self, q: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """(n_tips, 3) tip positions in the base frame (mm) at joint positions ``q``."""
        poses = self.link_poses(q)
        return np.array([tf.mul(poses[t.link][:3, :3], np.array(t.position_mm))
                         + poses[t.link][:3, 3] for t in self.tips]).reshape(-1, 3)
