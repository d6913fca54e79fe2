"""Rigid-body mass properties from voxels, and their exact combination.

Paper §3.2: parts have a homogeneous density; models (a bought servo) have a
fixed total mass spread over their inside voxels. The COM is the weighted mean
of voxel centres and the inertia the sum over voxels, each a small cube of
mass m and edge a (own inertia m·a²/6 about each axis, added exactly).

Units: geometry is in mm, mass properties are SI (kg, m, kg·m²) so they go to
the physics engine unconverted. The inertia tensor is about the COM, in the
axes of the frame the geometry was described in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from legbots_core.errors import GeometryError
from legbots_core.geometry import transforms as tf
from legbots_core.geometry.voxel import ColumnMoments, VoxelGrid

MM = 1e-3
"""Metres per millimetre."""
PLA_DENSITY_KG_M3 = 1250.0
"""Printed-part density (docs/facts.md: 1.25 g/cm³)."""


@dataclass(frozen=True)
class MassProperties:
    """Mass, centre of mass and inertia tensor of a rigid body.

    Attributes:
        mass_kg: total mass, kg.
        com_m: (3,) centre of mass, m.
        inertia_kgm2: (3, 3) inertia tensor about the COM, kg·m².
        volume_m3: material volume, m³.
    """

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kgm2: tuple[tuple[float, ...], ...]
    volume_m3: float

    @staticmethod
    def make(mass_kg: float, com_m: Sequence[float] | NDArray[np.float64],
             inertia_kgm2: NDArray[np.float64], volume_m3: float) -> MassProperties:
        """Build from arrays (symmetrizes the tensor)."""
        i = np.asarray(inertia_kgm2, dtype=np.float64)
        i = 0.5 * (i + i.T)
        c = np.asarray(com_m, dtype=np.float64)
        return MassProperties(
            float(mass_kg),
            (float(c[0]), float(c[1]), float(c[2])),
            tuple(tuple(float(v) for v in row) for row in i),
            float(volume_m3),
        )

    @property
    def com(self) -> NDArray[np.float64]:
        """(3,) centre of mass, m."""
        return np.array(self.com_m)

    @property
    def inertia(self) -> NDArray[np.float64]:
        """(3, 3) inertia about the COM, kg·m²."""
        return np.array(self.inertia_kgm2)

    def principal(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Principal moments (3,) ascending, kg·m², and axes (3, 3) as columns, det +1
        (:func:`eigh3`: the same bits on every CPU, where LAPACK's are its BLAS kernel's)."""
        moments, axes = eigh3(self.inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 2] = -axes[:, 2]
        return moments, axes

    def inertia_about(self, point_m: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """Inertia about ``point_m`` (parallel-axis theorem), kg·m²."""
        d = self.com - np.asarray(point_m, dtype=np.float64)
        return self.inertia + self.mass_kg * (tf.dot(d, d) * np.eye(3) - np.outer(d, d))

    def transformed(self, matrix: NDArray[np.float64]) -> MassProperties:
        """These properties after a rigid motion ``matrix`` (4×4, translation in **m**)."""
        r, t = matrix[:3, :3], matrix[:3, 3]
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-9):
            raise GeometryError("mass properties move only under rigid transforms")
        return MassProperties.make(self.mass_kg, tf.mul(r, self.com) + t,
                                   tf.mul(tf.mul(r, self.inertia), r.T),
                                   self.volume_m3)

    def is_physical(self, rel_tol: float = 1e-9) -> bool:
        """Positive mass, positive-definite tensor and the triangle inequality."""
        if not (self.mass_kg > 0 and np.all(np.isfinite(self.inertia))):
            return False
        m = np.linalg.eigvalsh(self.inertia)
        if m[0] <= 0:
            return False
        scale = rel_tol * float(m.sum())
        return bool(m[0] + m[1] >= m[2] - scale)


def eigh3(m: NDArray[np.float64], max_sweeps: int = 50
          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Eigenvalues (3,) ascending and unit eigenvectors (3, 3) as columns of a symmetric
    3×3, by cyclic Jacobi rotations in plain floats (Press et al., Numerical Recipes,
    §11.1), so that they have the same bits on every CPU: ``np.linalg.eigh`` runs LAPACK
    on the BLAS kernel OpenBLAS picks by the CPU, and a link's principal frame (what the
    URDF and the World give Bullet) differed in its last bits between two x86-64 CPUs.

    Each rotation zeroes one off-diagonal element; an element too small to change the
    diagonal beside it is set to zero, and the sweeps end when all three are zero.
    """
    a = [[float(m[i][j]) for j in range(3)] for i in range(3)]
    v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for sweep in range(max_sweeps):
        if a[0][1] == 0.0 and a[0][2] == 0.0 and a[1][2] == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            apq = a[p][q]
            if apq == 0.0:
                continue
            g = 100.0 * abs(apq)
            if sweep > 3 and abs(a[p][p]) + g == abs(a[p][p]) \
                    and abs(a[q][q]) + g == abs(a[q][q]):
                a[p][q] = a[q][p] = 0.0
                continue
            h = a[q][q] - a[p][p]
            if abs(h) + g == abs(h):
                t = apq / h
            else:
                theta = 0.5 * h / apq
                t = 1.0 / (abs(theta) + math.sqrt(1.0 + theta * theta))
                if theta < 0.0:
                    t = -t
            c = 1.0 / math.sqrt(1.0 + t * t)
            s = t * c
            for k in range(3):  # columns p, q of A J, then rows p, q of Jᵀ (A J)
                akp, akq = a[k][p], a[k][q]
                a[k][p], a[k][q] = c * akp - s * akq, s * akp + c * akq
            for k in range(3):
                apk, aqk = a[p][k], a[q][k]
                a[p][k], a[q][k] = c * apk - s * aqk, s * apk + c * aqk
            a[p][q] = a[q][p] = 0.0
            for k in range(3):
                vkp, vkq = v[k][p], v[k][q]
                v[k][p], v[k][q] = c * vkp - s * vkq, s * vkp + c * vkq
    order = sorted(range(3), key=lambda i: a[i][i])
    values = np.array([a[i][i] for i in order])
    vectors = np.array([[v[k][i] for i in order] for k in range(3)])
    return values, vectors


def combine(bodies: Sequence[MassProperties]) -> MassProperties:
    """Mass properties of several bodies rigidly joined (parallel-axis theorem).

    Exact: equals the properties of the joined voxel sets when the bodies are
    disjoint and share the lattice.
    """
    if not bodies:
        raise GeometryError("cannot combine zero bodies")
    mass = sum(b.mass_kg for b in bodies)
    com = sum((b.mass_kg * b.com for b in bodies), np.zeros(3)) / mass
    inertia = sum((b.inertia_about(com) for b in bodies), np.zeros((3, 3)))
    return MassProperties.make(mass, com, inertia, sum(b.volume_m3 for b in bodies))


def _mass(volume_m3: float, density_kg_m3: float | None, total_mass_kg: float | None) -> float:
    """The fixed mass, or density × volume; positive."""
    if total_mass_kg is not None:
        mass = float(total_mass_kg)
    else:
        assert density_kg_m3 is not None
        mass = float(density_kg_m3) * volume_m3
    if not mass > 0:
        raise GeometryError(f"mass must be positive, got {mass}")
    return mass


def from_voxels(grid: VoxelGrid, *, density_kg_m3: float | None = None,
                total_mass_kg: float | None = None,
                volume_m3: float | None = None) -> MassProperties:
    """Mass properties of the inside voxels of ``grid``.

    Exactly one of ``density_kg_m3`` (printed parts) and ``total_mass_kg``
    (bought models: the mass is spread evenly over the inside voxels) is given.
    ``volume_m3`` overrides the reported material volume (default: the voxels').
    Sums are taken over axis marginals, so the cost is one pass over the grid.

    Raises:
        GeometryError: no inside voxel, or both/neither mass argument.
    """
    if (density_kg_m3 is None) == (total_mass_kg is None):
        raise GeometryError("give exactly one of density_kg_m3 and total_mass_kg")
    occ = grid.occupancy
    n = grid.count
    if n == 0:
        raise GeometryError("no voxel inside the solid (is the part thinner than the pitch?)")
    p_m = grid.pitch_mm * MM
    volume = n * p_m**3
    mass = _mass(volume, density_kg_m3, total_mass_kg)
    x, y, z = (grid.axis_centres_mm(a) * MM for a in range(3))
    cxy = occ.sum(axis=2, dtype=np.int64)
    cxz = occ.sum(axis=1, dtype=np.int64)
    cyz = occ.sum(axis=0, dtype=np.int64)
    cx, cy, cz = cxy.sum(axis=1), cxy.sum(axis=0), cxz.sum(axis=0)
    mean = np.array([tf.dot(cx, x), tf.dot(cy, y), tf.dot(cz, z)]) / n
    # Central second moments, computed on coordinates relative to the mean.
    xr, yr, zr = x - mean[0], y - mean[1], z - mean[2]
    sxx, syy, szz = tf.dot(cx, xr**2) / n, tf.dot(cy, yr**2) / n, tf.dot(cz, zr**2) / n
    sxy = tf.dot(np.outer(xr, yr).ravel(), cxy.ravel()) / n
    sxz = tf.dot(np.outer(xr, zr).ravel(), cxz.ravel()) / n
    syz = tf.dot(np.outer(yr, zr).ravel(), cyz.ravel()) / n
    own = p_m**2 / 6.0  # a cube's own inertia per unit mass about each axis
    inertia = mass * np.array([
        [syy + szz + own, -sxy, -sxz],
        [-sxy, sxx + szz + own, -syz],
        [-sxz, -syz, sxx + syy + own],
    ])
    return MassProperties.make(mass, mean, inertia, volume if volume_m3 is None else volume_m3)


def from_columns(cm: ColumnMoments, *, density_kg_m3: float | None = None,
                 total_mass_kg: float | None = None) -> MassProperties:
    """Mass properties from column-integrated moments (see :func:`voxel.column_moments`).

    Exactly one of ``density_kg_m3`` and ``total_mass_kg`` is given; a fixed mass
    is spread evenly over the solid's volume.

    Raises:
        GeometryError: no material, or both/neither mass argument.
    """
    if (density_kg_m3 is None) == (total_mass_kg is None):
        raise GeometryError("give exactly one of density_kg_m3 and total_mass_kg")
    if not cm.volume_mm3 > 0:
        raise GeometryError("no material inside the voxel columns (is the part thinner than "
                            "the pitch?)")
    volume = cm.volume_mm3 * MM**3
    mass = _mass(volume, density_kg_m3, total_mass_kg)
    mean = np.asarray(cm.first_mm4) / cm.volume_mm3                     # about cm.about_mm
    central = np.asarray(cm.second_mm5) / cm.volume_mm3 - np.outer(mean, mean)  # mm²
    inertia = mass * (np.trace(central) * np.eye(3) - central) * MM**2
    com = (mean + np.asarray(cm.about_mm)) * MM
    return MassProperties.make(mass, com, inertia, volume)
