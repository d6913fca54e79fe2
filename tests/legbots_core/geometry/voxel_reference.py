"""The ray caster of :mod:`legbots_core.geometry.voxel` as first written: one
(triangle, column) pair at a time after a ``repeat``. The module's caster must give
exactly its crossings, bit for bit and in the same order (mass properties sum them
in order)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from legbots_core.geometry import voxel


def cast_reference(tri: NDArray[np.float64], origin_xy: NDArray[np.float64], pitch: float,
          n_cols: tuple[int, int], offsets: NDArray[np.float64] | None = None) -> voxel._Hits:
    """Every crossing of ``tri`` with the rays ``origin + (i + u_k, j + v_k)·pitch`` (jittered).

    ``offsets`` (K, 2) holds the (u_k, v_k) in pitch units, (½, ½) by default: the
    voxel-column centres. The K lattices are cast together (one pass of numpy).
    """
    p = pitch
    nx = n_cols[0]
    offs = np.array([[0.5, 0.5]]) if offsets is None else np.asarray(offsets, dtype=np.float64)
    # Drop triangles whose XY projection is degenerate (vertical walls).
    a, b, c = tri[:, 0, :], tri[:, 1, :], tri[:, 2, :]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep = np.abs(det) > 1e-12 * p * p
    a, b, c, det = a[keep], b[keep], c[keep], det[keep]
    empty = voxel._Hits(*(np.zeros(0, dtype=np.int64),) * 2, *(np.zeros(0),) * 4)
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
    shift = origin_xy + voxel._JITTER * p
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
    for u, v in ((a, b), (b, c), (c, a)):
        uy, vy, ux, vx = u[tr, 1], v[tr, 1], u[tr, 0], v[tr, 0]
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
    total = int(cols.sum())
    if total == 0:
        return empty
    r = np.repeat(np.arange(n_rows), cols)
    t = tr[r]
    ci = np.clip(ci0[r] + np.arange(total) - np.repeat(np.cumsum(cols) - cols, cols), 0, nx - 1)
    cj = cj_row[r]
    px = shift[0] + (ci + u[r]) * p
    py = y[r]

    k = coef[t]
    w1 = k[:, 0] * px + k[:, 1] * py + k[:, 2]
    w2 = k[:, 3] * px + k[:, 4] * py + k[:, 5]
    hit = (w1 >= 0.0) & (w2 >= 0.0) & (w1 + w2 <= 1.0)
    z = k[hit, 6] * px[hit] + k[hit, 7] * py[hit] + k[hit, 8]
    return voxel._Hits(ci[hit], cj[hit], px[hit], py[hit], z, np.sign(det[t[hit]]))
