/* The matrix product of legbots_core.geometry.transforms.mul (_mul_numpy) as one C loop.
 *
 * out[i, j] = ((a[i, 0]·b[0, j] + a[i, 1]·b[1, j]) + a[i, 2]·b[2, j]) + …: every product
 * rounded by itself and the sum over the inner index in index order, one IEEE double
 * operation for each of numpy's element-wise operations in _mul_numpy (setup.py builds this
 * without FMA contraction or fast-math), so the result has the same bits, and those do
 * not depend on the CPU the way a BLAS kernel's do (docs/sim-speed.md, The same bits on
 * every CPU). The numpy product stays as the oracle (tests/legbots_core/geometry) and as
 * the fallback when this module is not built. Its use: the compiler's thousand small
 * products per robot (mostly 4×4), where numpy's per-operation overhead was the cost.
 *
 * mul(a, b, n, p) -> bytearray of the (m, p) product, m = len(a) / (8·n): a is (m, n) and
 * b (n, p), both float64 and C-contiguous.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static PyObject *mul(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "mul(a, b, n, p) takes 4 arguments");
        return NULL;
    }
    Py_ssize_t n = PyLong_AsSsize_t(args[2]), p = PyLong_AsSsize_t(args[3]);
    if ((n == -1 || p == -1) && PyErr_Occurred()) return NULL;
    if (n < 1 || p < 0) {
        PyErr_SetString(PyExc_ValueError, "n must be positive and p not negative");
        return NULL;
    }
    Py_buffer ab, bb;
    if (PyObject_GetBuffer(args[0], &ab, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (PyObject_GetBuffer(args[1], &bb, PyBUF_C_CONTIGUOUS) < 0) {
        PyBuffer_Release(&ab);
        return NULL;
    }
    PyObject *out = NULL;
    const Py_ssize_t row = n * (Py_ssize_t)sizeof(double);
    if (ab.len % row || bb.len != row * p) {
        PyErr_SetString(PyExc_ValueError, "a must be (m, n) and b (n, p) float64");
        goto done;
    }
    Py_ssize_t m = ab.len / row;
    out = PyByteArray_FromStringAndSize(NULL, m * p * (Py_ssize_t)sizeof(double));
    if (out == NULL) goto done;
    const double *a = (const double *)ab.buf, *b = (const double *)bb.buf;
    double *o = (double *)PyByteArray_AS_STRING(out);
    for (Py_ssize_t i = 0; i < m; i++) {
        const double *ai = a + i * n;
        for (Py_ssize_t j = 0; j < p; j++) {
            double s = ai[0] * b[j];
            for (Py_ssize_t k = 1; k < n; k++) s = s + ai[k] * b[k * p + j];
            o[i * p + j] = s;
        }
    }
done:
    PyBuffer_Release(&ab);
    PyBuffer_Release(&bb);
    return out;
}

static PyMethodDef methods[] = {
    {"mul", (PyCFunction)(void (*)(void))mul, METH_FASTCALL,
     "mul(a, b, n, p) -> bytearray of the (m, p) product of a (m, n) and b (n, p)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_products",
                                    "The geometry's matrix product in C (see transforms.mul).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__products(void) { return PyModule_Create(&module); }
