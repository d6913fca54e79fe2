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

    # Per triangle, the barycentric weights w1, w2 and the plane height z are affine in the
    # column centre (x, y): precompute their coefficients so each (triangle, column) pair
    # costs one gather and three dot products.
    inv = 1.0 / det
    ex1, ey1 = (c[:, 0] - a[:, 0]) * inv, (c[:, 1] - a[:, 1]) * inv
    ex2, ey2 = (b[:, 0] - a[:, 0]) * inv, (b[:, 1] - a[:, 1]) * inv
    # w1 = (x-ax)*ey1 - (y-ay)*ex1 ; w2 = (y-ay)*ex2 - (x-ax)*ey2
    k1 = np.stack([ey1, -ex1, -(a[:, 0] * ey1 - a[:, 1] * ex1)], axis=1)
    k2 = np.stack([-ey2, ex2, -(a[:, 1] * ex2 - a[:, 0] * ey2)], axis=1)
    dz1, dz2 = b[:, 2] - a[:, 2], c[:, 2] - a[:, 2]
    # z = az + w1*(bz-az) + w2*(cz-az), with w0 = 1 - w1 - w2 multiplying az.
    kz = k1 * dz1[:, None] + k2 * dz2[:, None]
    kz[:, 2] += a[:, 2]
    coef = np.concatenate([k1, k2, kz], axis=1)  # (m, 9)

    # Candidate columns, scanline style: for every row of column centres crossing a
    # triangle's Y range, only the columns within the row's X cross-section (padded by
    # one) are tested, so the pairs number about the hits instead of the bounding boxes.
    shift = origin[:2] + _JITTER * p
    ymin = np.minimum(np.minimum(a[:, 1], b[:, 1]), c[:, 1])
    ymax = np.maximum(np.maximum(a[:, 1], b[:, 1]), c[:, 1])
    j0 = np.ceil((ymin - shift[1]) / p - 0.5).astype(np.int64)
    j1 = np.floor((ymax - shift[1]) / p - 0.5).astype(np.int64)
    rows = np.maximum(j1 - j0 + 1, 0)
    n_rows = int(rows.sum())
    if n_rows == 0:
        return VoxelGrid(np.zeros((nx, ny, nz), dtype=bool), origin, p)
    tr = np.repeat(np.arange(len(rows)), rows)
    cj_row = j0[tr] + np.arange(n_rows) - np.repeat(np.cumsum(rows) - rows, rows)
    y = shift[1] + (cj_row + 0.5) * p
    xlo = np.full(n_rows, np.inf)
    xhi = np.full(n_rows, -np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        uy, vy, ux, vx = u[tr, 1], v[tr, 1], u[tr, 0], v[tr, 0]
        dy = vy - uy
        crosses = (np.minimum(uy, vy) <= y) & (y <= np.maximum(uy, vy)) & (dy != 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            xe = ux + (y - uy) * (vx - ux) / dy
        xlo = np.where(crosses, np.minimum(xlo, xe), xlo)
        xhi = np.where(crosses, np.maximum(xhi, xe), xhi)
    ok = np.isfinite(xlo) & np.isfinite(xhi)
    ci0 = np.ceil((np.where(ok, xlo, 0.0) - shift[0]) / p - 0.5).astype(np.int64) - 1
    ci1 = np.floor((np.where(ok, xhi, 0.0) - shift[0]) / p - 0.5).astype(np.int64) + 1
    cols = np.where(ok, np.maximum(ci1 - ci0 + 1, 0), 0)
    total = int(cols.sum())
    if total == 0:
        return VoxelGrid(np.zeros((nx, ny, nz), dtype=bool), origin, p)
    r = np.repeat(np.arange(n_rows), cols)
    t = tr[r]
    ci = np.clip(ci0[r] + np.arange(total) - np.repeat(np.cumsum(cols) - cols, cols), 0, nx - 1)
    cj = cj_row[r]
    px = shift[0] + (ci + 0.5) * p
    py = y[r]

    k = coef[t]
    w1 = k[:, 0] * px + k[:, 1] * py + k[:, 2]
    w2 = k[:, 3] * px + k[:, 4] * py + k[:, 5]
    hit = (w1 >= 0.0) & (w2 >= 0.0) & (w1 + w2 <= 1.0)
    z = k[hit, 6] * px[hit] + k[hit, 7] * py[hit] + k[hit, 8]

    # First voxel centre above each hit; the small constant fixes the tie rule.
    kz_idx = np.clip(np.ceil((z - origin[2]) / p - 0.5 + 1e-6).astype(np.int64), 0, nz)
    flat = (ci[hit] * ny + cj[hit]) * (nz + 1) + kz_idx
    toggles = np.zeros(nx * ny * (nz + 1), dtype=np.uint8)
    np.bitwise_xor.at(toggles, flat, np.uint8(1))
    parity = np.bitwise_xor.accumulate(toggles.reshape(nx, ny, nz + 1), axis=2)
    return VoxelGrid(parity[:, :, :nz].view(np.bool_), origin, p)
