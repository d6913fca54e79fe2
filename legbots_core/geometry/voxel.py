"""Vectorized even-odd solid voxelization of a closed mesh.

The paper (§3.2) voxelizes parts and models on a 1 mm³ lattice with the
even-odd rule. Here a ray is cast along +Z through every voxel-column centre;
each triangle crossing flips the parity of every voxel centre above the hit, so
a voxel is inside when an odd number of surface crossings lies below its centre.
Everything is numpy: no Python loop over triangles or voxels (ECOSYSTEM §4).

The lattice is **global**: voxel centres sit at ``(i + ½)·pitch`` in the
mesh's frame for integer i, whatever the mesh's bounds. Two meshes voxelized
apart therefore hit exactly the same cells as their union voxelized at once,
which makes link combination exact (see :mod:`legbots_core.geometry.massprops`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from legbots_core.errors import GeometryError
from legbots_core.geometry.mesh import Mesh

# Column centres are shifted by an irrational fraction of the pitch so that no
# ray passes exactly through a triangle edge or vertex of an axis-aligned mesh
# (without it a box whose edges fall on column centres counts them twice).
_JITTER = np.array([np.sqrt(2.0) - 1.0, np.sqrt(3.0) - 1.0]) * 1e-7


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """A boolean occupancy grid on the global lattice.

    Attributes:
        occupancy: (nx, ny, nz) bool, True where the voxel centre is inside.
        origin_mm: (3,) corner of voxel (0, 0, 0), a multiple of the pitch.
        pitch_mm: edge length of a voxel, mm.
    """

    occupancy: NDArray[np.bool_]
    origin_mm: NDArray[np.float64]
    pitch_mm: float

    @property
    def count(self) -> int:
        """Number of inside voxels."""
        return int(np.count_nonzero(self.occupancy))

    @property
    def volume_mm3(self) -> float:
        """Inside volume, mm³."""
        return self.count * self.pitch_mm**3

    def axis_centres_mm(self, axis: int) -> NDArray[np.float64]:
        """Centre coordinates of the voxels along ``axis`` (n_axis,), mm."""
        n = self.occupancy.shape[axis]
        out: NDArray[np.float64] = self.origin_mm[axis] + (np.arange(n) + 0.5) * self.pitch_mm
        return out

    def centres_mm(self) -> NDArray[np.float64]:
        """(k, 3) centres of the inside voxels, mm."""
        idx = np.argwhere(self.occupancy)
        centres: NDArray[np.float64] = self.origin_mm + (idx + 0.5) * self.pitch_mm
        return centres


def _lattice(lo: NDArray[np.float64], hi: NDArray[np.float64],
             pitch: float) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Lattice-aligned origin and shape covering [lo, hi] padded by one voxel."""
    start = np.floor(lo / pitch) - 1.0
    stop = np.ceil(hi / pitch) + 1.0
    return start * pitch, (stop - start).astype(np.int64)


def voxelize(mesh: Mesh, pitch_mm: float = 1.0) -> VoxelGrid:
    """Voxelize a closed mesh by ray parity along +Z.

    Args:
        mesh: a closed mesh (several disjoint shells are fine).
        pitch_mm: voxel edge length, mm (> 0).

    Returns:
        The occupancy grid on the global lattice, padded by one voxel.

    Raises:
        GeometryError: empty mesh or non-positive pitch.
    """
    if not pitch_mm > 0.0:
        raise GeometryError(f"voxel pitch must be positive, got {pitch_mm}")
    tri = mesh.triangles
    if len(tri) == 0:
        raise GeometryError("cannot voxelize an empty mesh")
    p = float(pitch_mm)
    origin, shape = _lattice(mesh.vertices.min(axis=0), mesh.vertices.max(axis=0), p)
    nx, ny, nz = (int(v) for v in shape)

    # Drop triangles whose XY projection is degenerate (vertical walls).
    a, b, c = tri[:, 0, :], tri[:, 1, :], tri[:, 2, :]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep = np.abs(det) > 1e-12 * p * p
    a, b, c, det = a[keep], b[keep], c[keep], det[keep]

    # Columns whose centres fall in each triangle's XY bounding box (inclusive).
    tmin = np.minimum(np.minimum(a, b), c)[:, :2]
    tmax = np.maximum(np.maximum(a, b), c)[:, :2]
    shift = origin[:2] + _JITTER * p
    i0 = np.ceil((tmin - shift) / p - 0.5).astype(np.int64)
    i1 = np.floor((tmax - shift) / p - 0.5).astype(np.int64)
    span = np.maximum(i1 - i0 + 1, 0)
    counts = span[:, 0] * span[:, 1]
    total = int(counts.sum())
    if total == 0:
        return VoxelGrid(np.zeros((nx, ny, nz), dtype=bool), origin, p)

    t = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    ci = i0[t, 0] + local // span[t, 1]
    cj = i0[t, 1] + local % span[t, 1]
    px = shift[0] + (ci + 0.5) * p
    py = shift[1] + (cj + 0.5) * p

    # 2-D barycentric coordinates of the column centre in the projected triangle.
    at, bt, ct, dt = a[t], b[t], c[t], det[t]
    w1 = ((px - at[:, 0]) * (ct[:, 1] - at[:, 1]) - (py - at[:, 1]) * (ct[:, 0] - at[:, 0])) / dt
    w2 = ((bt[:, 0] - at[:, 0]) * (py - at[:, 1]) - (bt[:, 1] - at[:, 1]) * (px - at[:, 0])) / dt
    w0 = 1.0 - w1 - w2
    hit = (w0 >= 0.0) & (w1 >= 0.0) & (w2 >= 0.0)
    z = w0[hit] * at[hit, 2] + w1[hit] * bt[hit, 2] + w2[hit] * ct[hit, 2]

    # First voxel centre above each hit; the small constant fixes the tie rule.
    k = np.ceil((z - origin[2]) / p - 0.5 + 1e-6).astype(np.int64)
    k = np.clip(k, 0, nz)
    flat = (ci[hit] * ny + cj[hit]) * (nz + 1) + k
    toggles = np.bincount(flat, minlength=nx * ny * (nz + 1)).reshape(nx, ny, nz + 1)
    parity = np.cumsum(toggles & 1, axis=2, dtype=np.uint8) & 1
    return VoxelGrid(parity[:, :, :nz].astype(bool), origin, p)
