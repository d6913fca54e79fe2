"""Homogeneous 4×4 transforms (lengths in mm, angles in degrees at the API).

All functions return fresh float64 arrays of shape (4, 4). Rotations follow the
right-hand rule; `rotation_xyz` applies X first, then Y, then Z (extrinsic),
the OpenSCAD ``rotate([x, y, z])`` convention used by the paper's components.

Products go through :func:`mul` and :func:`dot`, not numpy's ``@``: what the compiler
stores must have the same bits on every CPU (docs/sim-speed.md, The same bits on every
CPU).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

try:  # the product in C (setup.py); _mul_numpy is its oracle and fallback
    from legbots_core.geometry import _products
except ImportError:  # pragma: no cover - a tree whose kernels are not built
    _products = None  # type: ignore[assignment]

Matrix = NDArray[np.float64]


def mul(a: NDArray[np.float64] | Sequence[float], b: NDArray[np.float64] | Sequence[float]
        ) -> Matrix:
    """``a @ b`` with the same bits on every CPU, for the small products of geometry.

    numpy hands a float64 ``@`` to BLAS, whose kernel OpenBLAS picks by the CPU at run
    time (fused multiply-adds or not, another order of the sum): compiled placements,
    meshes and mass properties differed in their last bits between two x86-64 CPUs, so a
    store shared by a cluster held whichever node compiled a robot first, and a run's
    scores depended on it. Here every product is rounded by itself and the sum over the
    inner index runs in index order: in C (``_products.c``) when it is built, else in
    numpy's element-wise operations (:func:`_mul_numpy`, its oracle), with the same bits.

    Args:
        a: (..., m, n) or (n,).
        b: (n, p) or (n,).

    Returns:
        (..., m, p), (..., m), (p,) or a 0-d array, as ``a @ b``.
    """
    a_ = np.asarray(a, dtype=np.float64)
    b_ = np.asarray(b, dtype=np.float64)
    a2 = a_[None, :] if a_.ndim == 1 else a_
    b2 = b_[:, None] if b_.ndim == 1 else b_
    n = a2.shape[-1]
    if b2.ndim != 2 or b2.shape[0] != n:
        raise ValueError(f"cannot multiply shapes {a_.shape} and {b_.shape}")
    out: Matrix
    if _products is None:
        out = _mul_numpy(a2, b2)
    else:
        p = b2.shape[1]
        raw = _products.mul(np.ascontiguousarray(a2), np.ascontiguousarray(b2), n, p)
        out = np.frombuffer(raw, dtype=np.float64).reshape(*a2.shape[:-1], p)
    if b_.ndim == 1:
        out = out[..., 0]
    if a_.ndim == 1:
        out = out[0]
    return out


def _mul_numpy(a: Matrix, b: Matrix) -> Matrix:
    """:func:`mul` of a (..., m, n) and b (n, p) in numpy's element-wise operations (which
    never fuse a multiply and an add): the C kernel's oracle, and its fallback."""
    out: Matrix = a[..., :, 0:1] * b[0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k:k + 1] * b[k]
    return out


def dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Σ a·b over two long vectors with the same bits on every CPU (see :func:`mul`): the
    products rounded one by one, summed in numpy's pairwise order."""
    return float(np.add.reduce(np.asarray(a, dtype=np.float64) * b))


def norm(v: NDArray[np.float64] | Sequence[float]) -> float:
    """The Euclidean length of a vector, as :func:`dot` sums (``np.linalg.norm`` of a
    vector is a BLAS dot product)."""
    a = np.asarray(v, dtype=np.float64)
    return float(np.sqrt(dot(a, a)))


def identity() -> Matrix:
    """The identity transform."""
    return np.eye(4)


def translation(offset_mm: Sequence[float]) -> Matrix:
    """Translation by ``offset_mm`` (3,)."""
    m = np.eye(4)
    m[:3, 3] = np.asarray(offset_mm, dtype=np.float64)
    return m


def rotation_axis_angle(axis: Sequence[float], angle_deg: float) -> Matrix:
    """Rotation of ``angle_deg`` about ``axis`` (any non-zero 3-vector), Rodrigues' formula."""
    a = np.asarray(axis, dtype=np.float64)
    n = norm(a)
    if n == 0.0:
        raise ValueError("rotation axis must be non-zero")
    x, y, z = a / n
    t = np.deg2rad(angle_deg)
    c, s = np.cos(t), np.sin(t)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + s * k + (1.0 - c) * mul(k, k)
    return m


def rotation_xyz(angles_deg: Sequence[float]) -> Matrix:
    """Rotation about X, then Y, then Z (extrinsic, degrees), as OpenSCAD ``rotate([x,y,z])``."""
    ax, ay, az = (float(v) for v in angles_deg)
    return mul(mul(rotation_axis_angle((0, 0, 1), az), rotation_axis_angle((0, 1, 0), ay)),
               rotation_axis_angle((1, 0, 0), ax))


def scaling(factors: Sequence[float]) -> Matrix:
    """Axis-aligned scaling (3,)."""
    m = np.eye(4)
    m[0, 0], m[1, 1], m[2, 2] = (float(v) for v in factors)
    return m


def as_matrix(m: Sequence[Sequence[float]] | NDArray[np.float64]) -> Matrix:
    """Validate and copy a general affine 4×4 (last row must be 0 0 0 1)."""
    a = np.array(m, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {a.shape}")
    # np.allclose's test (|x - y| <= 1e-8 + 1e-5·|y|, NaN fails), in plain floats:
    # it runs for every transform of every CSG tree, where allclose costs 70 µs.
    if not all(abs(x - y) <= 1e-8 + 1e-5 * abs(y)
               for x, y in zip(a[3].tolist(), (0.0, 0.0, 0.0, 1.0), strict=True)):
        raise ValueError("the last row of an affine 4x4 must be (0, 0, 0, 1)")
    if not np.all(np.isfinite(a)):
        raise ValueError("matrix entries must be finite")
    return a


def is_rigid(m: Matrix, tol: float = 1e-9) -> bool:
    """True when ``m`` is a proper rigid motion (rotation + translation)."""
    r = m[:3, :3]
    return bool(np.allclose(r.T @ r, np.eye(3), atol=tol) and np.linalg.det(r) > 0)


def invert_rigid(m: Matrix) -> Matrix:
    """Inverse of a rigid transform (cheaper and exact-er than a general inverse)."""
    out = np.eye(4)
    r = m[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -mul(r.T, m[:3, 3])
    return out
