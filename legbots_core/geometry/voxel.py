"""Vectorized even-odd solid voxelization of a closed mesh.

The paper (§3.2) voxelizes parts and models on a 1 mm³ lattice with the
even-odd rule. Here a ray is cast along +Z through every voxel-column centre;
each triangle crossing flips the parity of every voxel centre above the hit, so
a voxel is inside when an odd number of surface crossings lies below its centre.
No Python loop over triangles or voxels (docs/ecosystem.md §4): the ray caster is a C
kernel (``_voxcast.c``, built by setup.py) that gives the numpy caster's crossings bit
for bit, in its order; the numpy caster is its oracle and the fallback without it.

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
from legbots_core.geometry import transforms as tf
from legbots_core.geometry.mesh import Mesh

try:  # the caster in C (setup.py); the numpy caster below is its oracle and fallback
    from legbots_core.geometry import _voxcast
except ImportError:  # pragma: no cover - a tree whose kernels are not built
    _voxcast = None  # type: ignore[assignment]

# Column centres are shifted by an irrational fraction of the pitch so that no
# ray passes exactly through a triangle edge or vertex of an axis-aligned mesh
# (without it a box whose edges fall on column centres counts them twice).
_JITTER = np.array([np.sqrt(2.0) - 1.0, np.sqrt(3.0) - 1.0]) * 1e-7
_DENSE = 4
"""Rows of at most this many candidate columns are tested as one dense block."""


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


@dataclass(frozen=True, eq=False)
class _Hits:
    """Crossings of +Z rays through column centres with a mesh's triangles.

    Attributes:
        i: (h,) column index along x.
        j: (h,) column index along y.
        x: (h,) column centre x, mm.
        y: (h,) column centre y, mm.
        z: (h,) crossing height, mm.
        sign: (h,) +1 where the ray leaves the solid upwards... i.e. the sign of the
            triangle's projected area (+1: facing up, an exit; −1: an entry).
    """

    i: NDArray[np.int64]
    j: NDArray[np.int64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    z: NDArray[np.float64]
    sign: NDArray[np.float64]


def _cast(tri: NDArray[np.float64], origin_xy: NDArray[np.float64], pitch: float,
          n_cols: tuple[int, int], offsets: NDArray[np.float64] | None = None) -> _Hits:
    """Every crossing of ``tri`` with the rays ``origin + (i + u_k, j + v_k)·pitch`` (jittered).

    ``offsets`` (K, 2) holds the (u_k, v_k) in pitch units, (½, ½) by default: the
    voxel-column centres. The C caster (``_voxcast.c``) when it is built, which gives
    :func:`_cast_numpy`'s crossings bit for bit and in its order (the mass properties
    sum them in that order) at a fraction of its cost; else :func:`_cast_numpy`.
    """
    if _voxcast is None:
        return _cast_numpy(tri, origin_xy, pitch, n_cols, offsets)
    offs = np.array([[0.5, 0.5]]) if offsets is None else np.asarray(offsets, dtype=np.float64)
    shift = origin_xy + _JITTER * pitch
    got = _voxcast.cast(np.ascontiguousarray(tri, dtype=np.float64).data, float(shift[0]),
                        float(shift[1]), float(pitch), int(n_cols[0]),
                        np.ascontiguousarray(offs, dtype=np.float64).data)
    n = len(got) // 48  # six arrays of n 8-byte values, one after another
    if n == 0:
        return _Hits(*(np.zeros(0, dtype=np.int64),) * 2, *(np.zeros(0),) * 4)
    i, j = (np.frombuffer(got, dtype=np.int64, count=n, offset=8 * n * k) for k in (0, 1))
    x, y, z, sign = (np.frombuffer(got, dtype=np.float64, count=n, offset=8 * n * k)
                     for k in (2, 3, 4, 5))
    return _Hits(i, j, x, y, z, sign)


def _cast_numpy(tri: NDArray[np.float64], origin_xy: NDArray[np.float64], pitch: float,
                n_cols: tuple[int, int], offsets: NDArray[np.float64] | None = None) -> _Hits:
    """:func:`_cast` in numpy: the C caster's oracle and fallback.

    The K lattices are cast together (one pass of numpy).
    """
    p = pitch
    nx = n_cols[0]
    offs = np.array([[0.5, 0.5]]) if offsets is None else np.asarray(offsets, dtype=np.float64)
    # Drop triangles whose XY projection is degenerate (vertical walls).
    a, b, c = tri[:, 0, :], tri[:, 1, :], tri[:, 2, :]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep = np.abs(det) > 1e-12 * p * p
    a, b, c, det = a[keep], b[keep], c[keep], det[keep]
    empty = _Hits(*(np.zeros(0, dtype=np.int64),) * 2, *(np.zeros(0),) * 4)
    if len(det) == 0:
        return empty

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
    shift = origin_xy + _JITTER * p
    n_tri, n_off = len(det), len(offs)
    ymin = np.minimum(np.minimum(a[:, 1], b[:, 1]), c[:, 1])
    ymax = np.maximum(np.maximum(a[:, 1], b[:, 1]), c[:, 1])
    # One entry per (triangle, lattice): rows j with shift_y + (j + v_k)·p inside the range.
    tk_t = np.repeat(np.arange(n_tri), n_off)
    tk_k = np.tile(np.arange(n_off), n_tri)
    v = offs[tk_k, 1]
    j0 = np.ceil((ymin[tk_t] - shift[1]) / p - v).astype(np.int64)
    j1 = np.floor((ymax[tk_t] - shift[1]) / p - v).astype(np.int64)
    rows = np.maximum(j1 - j0 + 1, 0)
    n_rows = int(rows.sum())
    if n_rows == 0:
        return empty
    tkr = np.repeat(np.arange(len(rows)), rows)
    tr = tk_t[tkr]
    kr = tk_k[tkr]
    cj_row = j0[tkr] + np.arange(n_rows) - np.repeat(np.cumsum(rows) - rows, rows)
    y = shift[1] + (cj_row + offs[kr, 1]) * p
    xlo = np.full(n_rows, np.inf)
    xhi = np.full(n_rows, -np.inf)
    ax, ay, bx, by, cx, cy = (np.ascontiguousarray(q[:, i]) for q in (a, b, c) for i in (0, 1))
    for ux_t, uy_t, vx_t, vy_t in ((ax, ay, bx, by), (bx, by, cx, cy), (cx, cy, ax, ay)):
        uy, vy, ux, vx = uy_t[tr], vy_t[tr], ux_t[tr], vx_t[tr]
        dy = vy - uy
        crosses = (np.minimum(uy, vy) <= y) & (y <= np.maximum(uy, vy)) & (dy != 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            xe = ux + (y - uy) * (vx - ux) / dy
        xlo = np.where(crosses, np.minimum(xlo, xe), xlo)
        xhi = np.where(crosses, np.maximum(xhi, xe), xhi)
    ok = np.isfinite(xlo) & np.isfinite(xhi)
    u = offs[kr, 0]
    ci0 = np.ceil((np.where(ok, xlo, 0.0) - shift[0]) / p - u).astype(np.int64) - 1
    ci1 = np.floor((np.where(ok, xhi, 0.0) - shift[0]) / p - u).astype(np.int64) + 1
    cols = np.where(ok, np.maximum(ci1 - ci0 + 1, 0), 0)
    if int(cols.sum()) == 0:
        return empty
    # Each row's candidates are columns ci0 .. ci0 + cols - 1 (clipped to the grid). The
    # barycentric weights w = k·(px, py, 1) are summed as (k0·px + k1·py) + k2, with the
    # row's k1·py formed once per row: the same products and sums for every pair.
    k0, k3 = coef[tr, 0], coef[tr, 3]
    k1y, k4y = coef[tr, 1] * y, coef[tr, 4] * y
    k2, k5 = coef[tr, 2], coef[tr, 5]
    # Most rows hold a few candidates (the one or two columns in the cross-section and the
    # padding): those are tested as one dense (rows, _DENSE) block, the rest pair by pair.
    dense = np.flatnonzero((cols > 0) & (cols <= _DENSE))
    wide = np.flatnonzero(cols > _DENSE)
    pos = np.arange(_DENSE)
    dci = np.clip(ci0[dense, None] + pos, 0, nx - 1)
    dpx = shift[0] + (dci + u[dense, None]) * p
    w1 = k0[dense, None] * dpx + k1y[dense, None] + k2[dense, None]
    w2 = k3[dense, None] * dpx + k4y[dense, None] + k5[dense, None]
    dhit = (w1 >= 0.0) & (w2 >= 0.0) & (w1 + w2 <= 1.0) & (pos < cols[dense, None])
    hr, hc = np.nonzero(dhit)  # row-major: rows in order, columns ascending
    row_d, ci_d, px_d = dense[hr], dci[hr, hc], dpx[hr, hc]
    wc = cols[wide]
    n_wide = int(wc.sum())
    r = np.repeat(wide, wc)
    ci = np.clip(ci0[r] + np.arange(n_wide) - np.repeat(np.cumsum(wc) - wc, wc), 0, nx - 1)
    px = shift[0] + (ci + u[r]) * p
    w1 = k0[r] * px + k1y[r] + k2[r]
    w2 = k3[r] * px + k4y[r] + k5[r]
    hit = (w1 >= 0.0) & (w2 >= 0.0) & (w1 + w2 <= 1.0)
    row_w, ci_w, px_w = r[hit], ci[hit], px[hit]
    # The two hit lists back into row order: they share no row and each is in row order,
    # so a stable sort by row keeps every row's hits as they were.
    o = np.argsort(np.concatenate((row_d, row_w)), kind="stable")
    row, ci_h, px_h = (np.concatenate(pair)[o] for pair in ((row_d, row_w), (ci_d, ci_w),
                                                            (px_d, px_w)))
    t = tr[row]
    py = y[row]
    z = coef[t, 6] * px_h + coef[t, 7] * py + coef[t, 8]
    return _Hits(ci_h, cj_row[row], px_h, py, z, np.sign(det[t]))


def _prepare(mesh: Mesh, pitch_mm: float) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                   NDArray[np.int64]]:
    if not pitch_mm > 0.0:
        raise GeometryError(f"voxel pitch must be positive, got {pitch_mm}")
    tri = mesh.triangles
    if len(tri) == 0:
        raise GeometryError("cannot voxelize an empty mesh")
    origin, shape = _lattice(mesh.vertices.min(axis=0), mesh.vertices.max(axis=0),
                             float(pitch_mm))
    return tri, origin, shape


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
    tri, origin, shape = _prepare(mesh, pitch_mm)
    p = float(pitch_mm)
    nx, ny, nz = (int(v) for v in shape)
    h = _cast(tri, origin[:2], p, (nx, ny))
    # First voxel centre above each hit; the small constant fixes the tie rule.
    kz_idx = np.clip(np.ceil((h.z - origin[2]) / p - 0.5 + 1e-6).astype(np.int64), 0, nz)
    flat = (h.i * ny + h.j) * (nz + 1) + kz_idx
    toggles = np.zeros(nx * ny * (nz + 1), dtype=np.uint8)
    np.bitwise_xor.at(toggles, flat, np.uint8(1))
    parity = np.bitwise_xor.accumulate(toggles.reshape(nx, ny, nz + 1), axis=2)
    return VoxelGrid(parity[:, :, :nz].view(np.bool_), origin, p)


@dataclass(frozen=True)
class ColumnMoments:
    """Volume moments of a solid integrated over voxel columns, exactly along Z.

    The rays of :func:`voxelize` cross the surface at known heights; between an
    entry and an exit the column is solid, so each column's length and its first
    and second moments along Z are exact (no centre sampling), while X and Y are
    sampled at the (sub-)column centres (midpoint rule, exact for planar faces
    that do not end inside the column). Moments are about ``about_mm``.

    Attributes:
        volume_mm3: ∫ dV.
        first_mm4: (3,) ∫ r dV.
        second_mm5: (3, 3) ∫ r rᵀ dV.
        about_mm: (3,) the point the moments are taken about.
        columns: number of columns with material.
    """

    volume_mm3: float
    first_mm4: tuple[float, float, float]
    second_mm5: tuple[tuple[float, ...], ...]
    about_mm: tuple[float, float, float]
    columns: int


_PLASTIC = 1.324717957244746
"""The plastic number g (g³ = g + 1): the R2 sequence's generator (M. Roberts, 2018)."""


def sample_offsets(n: int) -> NDArray[np.float64]:
    """n ray offsets in the unit square from the R2 low-discrepancy sequence.

    frac(½ + k·(1/g, 1/g²)) for k = 0..n−1: spread evenly in every direction, so
    no edge direction (0°, 45°, ...) lines the samples up the way a regular
    sub-grid would (a 24 × 36 box turned 45° loses 2.5 % of its area on the
    voxel lattice itself, 0.1 % with 8 R2 rays).
    """
    k = np.arange(n)[:, None]
    u = np.mod(0.5 + k * np.array([1.0 / _PLASTIC, 1.0 / _PLASTIC**2]), 1.0)
    centred: NDArray[np.float64] = u - u.mean(axis=0) + 0.5  # no COM bias; tiles the same
    return centred


def column_moments(mesh: Mesh, pitch_mm: float = 1.0, samples: int = 8) -> ColumnMoments:
    """Integrate a closed mesh's volume moments over voxel columns.

    Args:
        mesh: closed, consistently oriented (outward) mesh.
        pitch_mm: voxel pitch.
        samples: rays per voxel column (offsets from :func:`sample_offsets`);
            each ray stands for pitch²/samples of area.

    Raises:
        GeometryError: empty mesh, bad pitch or sample count.
    """
    if samples < 1:
        raise GeometryError("samples must be at least 1")
    tri, origin, shape = _prepare(mesh, pitch_mm)
    p = float(pitch_mm)
    about = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
    h = _cast(tri - about, origin[:2] - about[:2], p, (int(shape[0]), int(shape[1])),
              sample_offsets(samples))
    area = p * p / samples
    # inside(z) steps by −sign at each crossing, so ∫ z^k dz = Σ sign·z^(k+1)/(k+1).
    m0 = h.sign * h.z
    m1 = h.sign * h.z**2 / 2.0
    m2 = h.sign * h.z**3 / 3.0
    vol = area * float(m0.sum())
    first = area * np.array([tf.dot(h.x, m0), tf.dot(h.y, m0), m1.sum()])
    sxx = area * tf.dot(h.x**2, m0)
    syy = area * tf.dot(h.y**2, m0)
    szz = area * float(m2.sum())
    sxy = area * tf.dot(h.x * h.y, m0)
    sxz = area * tf.dot(h.x, m1)
    syz = area * tf.dot(h.y, m1)
    second = ((sxx, sxy, sxz), (sxy, syy, syz), (sxz, syz, szz))
    cols = 0
    if len(h.i):  # distinct columns hit: a mark per column (the count np.unique gives)
        flat = h.i * int(shape[1]) + h.j
        n_flat = int(shape[0]) * int(shape[1])
        if int(flat.min()) >= 0 and int(flat.max()) < n_flat:
            marks = np.zeros(n_flat, dtype=np.bool_)
            marks[flat] = True
            cols = int(np.count_nonzero(marks))
        else:  # not reached: the lattice is padded around the mesh
            cols = len(np.unique(flat))
    return ColumnMoments(vol, (float(first[0]), float(first[1]), float(first[2])), second,
                         (float(about[0]), float(about[1]), float(about[2])), cols)
