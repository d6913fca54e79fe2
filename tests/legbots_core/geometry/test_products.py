"""The products and the eigen-decomposition of the compiler (transforms.mul, transforms.dot,
massprops.eigh3): numpy's ``@`` and ``eigh`` to within rounding, and a fixed order of
operations, which is what makes them CPU-independent (tests/components/test_cpu.py runs
the compiler on several BLAS kernels)."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from legbots_core.geometry import transforms as tf
from legbots_core.geometry.massprops import eigh3

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def sequential(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b in plain Python floats, each sum from the first inner index on."""
    out = np.empty((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            s = a[i, 0] * b[0, j]
            for k in range(1, a.shape[1]):
                s = s + a[i, k] * b[k, j]
            out[i, j] = s
    return out


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 5), st.integers(1, 4), st.integers(1, 5), st.data())
def test_mul_is_the_sequential_sum_bit_for_bit_and_numpys_product(m, n, p, data):
    a = data.draw(arrays(np.float64, (m, n), elements=finite))
    b = data.draw(arrays(np.float64, (n, p), elements=finite))
    got = tf.mul(a, b)
    assert got.shape == (a @ b).shape
    assert np.array_equal(got, sequential(a, b))
    assert np.allclose(got, a @ b, rtol=1e-12, atol=1e-9)


any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


def bits(x: np.ndarray) -> bytes:
    """Every bit, −0.0 included; a NaN as the one NaN (a product of two NaNs keeps one
    operand's payload, which numpy's vector loops and C pick differently)."""
    x = np.asarray(x, dtype=np.float64)
    return np.ascontiguousarray(np.where(np.isnan(x), np.nan, x)).tobytes()


def test_the_c_product_is_built():
    assert tf._products is not None, "setup.py builds legbots_core/geometry/_products.c"


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 3), st.integers(1, 6), st.integers(1, 5), st.integers(0, 5),
       st.booleans(), st.data())
def test_the_c_product_has_the_numpy_products_bits(lead, m, n, p, strided, data):
    """Any doubles (infinities, NaNs, signed zeros, subnormals), stacked and strided
    operands: the kernel gives _mul_numpy's bits (NaN payloads apart), so the same stored
    robots."""
    shape = (lead, m, n) if lead else (m, n)
    a = data.draw(arrays(np.float64, shape, elements=any_float))
    b = data.draw(arrays(np.float64, (2 * n if strided else n, p), elements=any_float))
    b = b[::2] if strided else b
    with np.errstate(all="ignore"):  # overflow and NaNs are the point here
        got, want, at = tf.mul(a, b), tf._mul_numpy(a, b), a @ b
    assert got.shape == at.shape and got.flags.writeable
    assert bits(got) == bits(want)


def test_the_c_product_of_a_mesh_is_numpys():
    rng = np.random.default_rng(3)
    pts = rng.standard_normal((20_000, 3)) * 50.0
    r = tf.rotation_xyz((10.0, -30.0, 75.0))[:3, :3]
    assert bits(tf.mul(pts, r.T)) == bits(tf._mul_numpy(pts, r.T))


def test_mul_takes_the_shapes_of_at():
    rng = np.random.default_rng(1)
    m, v, pts = rng.random((4, 4)), rng.random(4), rng.random((7, 3))
    assert tf.mul(m, v).shape == (4,)
    assert tf.mul(v, m).shape == (4,)
    assert np.ndim(tf.mul(v, v)) == 0
    assert tf.mul(pts, m[:3, :3].T).shape == (7, 3)
    assert np.allclose(tf.mul(v, m), v @ m, rtol=1e-14)
    assert np.isclose(float(tf.mul(v, v)), v @ v, rtol=1e-14)


def test_dot_and_norm_agree_with_numpy():
    rng = np.random.default_rng(2)
    a, b = rng.standard_normal(10_001), rng.standard_normal(10_001)
    assert np.isclose(tf.dot(a, b), a @ b, rtol=1e-12)
    assert np.isclose(tf.norm(a), np.linalg.norm(a), rtol=1e-14)
    assert tf.dot(a, b) == float(np.add.reduce(a * b))


symmetric = arrays(np.float64, (3, 3), elements=st.floats(-1.0, 1.0, allow_nan=False)).map(
    lambda a: a + a.T)


# An off-diagonal entry whose square underflows: the eigenvalues are 0 and +-0.09375 (the
# characteristic polynomial is -l^3 + l (e^2 + 0.09375^2)). Hypothesis found it; LAPACK's
# eigenvalues-only path (numpy's eigvalsh: dsterf, which works on the squared off-diagonal)
# gives +-0.09375183 for it, its path with vectors (numpy's eigh) the exact values.
_TINY_OFF_DIAGONAL = np.array([[0.0, 1.92380573e-161, 0.0], [1.92380573e-161, 0.0, 0.09375],
                               [0.0, 0.09375, 0.0]])


@settings(max_examples=300, deadline=None)
@given(symmetric, st.sampled_from([1.0, 1e-6, 1e-9]))
@example(_TINY_OFF_DIAGONAL, 1.0)
def test_eigh3_decomposes_a_symmetric_matrix_as_eigh_does(a, scale):
    a = a * scale  # inertia tensors of the corpus are 1e-9 to 1e-4 kg m^2
    w, v = eigh3(a)
    big = max(float(np.abs(a).max()), 1e-300)
    assert np.all(np.diff(w) >= 0)
    assert np.allclose(v.T @ v, np.eye(3), atol=1e-13)
    assert np.allclose(v @ np.diag(w) @ v.T, a, atol=1e-13 * big)
    assert np.allclose(w, np.linalg.eigh(a)[0], atol=1e-13 * big)


def test_eigh3_of_a_tiny_off_diagonal_gives_the_characteristic_roots():
    w, _ = eigh3(_TINY_OFF_DIAGONAL)
    assert np.allclose(w, [-0.09375, 0.0, 0.09375], rtol=0.0, atol=1e-15)


def test_eigh3_of_a_diagonal_matrix_is_its_diagonal_sorted_exactly():
    w, v = eigh3(np.diag([3.0, 1.0, 2.0]))
    assert w.tolist() == [1.0, 2.0, 3.0]
    assert np.array_equal(np.abs(v), np.eye(3)[:, [1, 2, 0]])
