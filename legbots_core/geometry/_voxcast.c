/* The ray caster of legbots_core.geometry.voxel (_cast_numpy) as one C loop.
 *
 * Every crossing of a triangle with the +Z rays through shift + (i + u_k, j + v_k)·pitch,
 * in the numpy caster's order (triangle, then lattice k, then row j, then column i
 * ascending) and with its very operations, one IEEE double operation for one numpy
 * element operation, in the same order (setup.py builds this without FMA contraction or
 * fast-math): the crossings are the same bits, so the mass properties summed from them
 * in numpy are too. The numpy caster stays as the oracle (tests/legbots_core/geometry)
 * and as the fallback when this module is not built.
 *
 * cast(tri, shift0, shift1, pitch, nx, offsets) -> one bytearray holding the n crossings'
 * i, j, x, y, z and sign one array after another (n values each, 48·n bytes): tri is
 * (m, 3, 3) float64 C-ordered, offsets (K, 2) float64; i and j are int64, the rest
 * float64. The GIL is released while casting.
 *
 * The crossings are collected in a per-thread scratch that is kept between calls: fresh
 * memory costs a page fault per page (expensive in a virtual machine), and six growing
 * arrays per call cost more than the cast itself.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    int64_t *i, *j;
    double *x, *y, *z, *s;
    size_t n, cap;
} Hits;

static _Thread_local Hits scratch;
/* Crossings the scratch may keep between calls (48 bytes each): a larger one is freed. */
#define SCRATCH_KEPT ((size_t)1 << 20)

static int hits_grow(Hits *h) {
    size_t cap = h->cap ? 2 * h->cap : 4096;
    void *p;
#define GROW(f, T) p = realloc(h->f, cap * sizeof(T)); if (!p) return -1; h->f = p;
    GROW(i, int64_t) GROW(j, int64_t) GROW(x, double) GROW(y, double) GROW(z, double)
    GROW(s, double)
#undef GROW
    h->cap = cap;
    return 0;
}

static inline double dmin(double a, double b) { return a < b ? a : b; }
static inline double dmax(double a, double b) { return a > b ? a : b; }

/* One edge's crossing with the row at height y: the x of the crossing folded into
 * [lo, hi] (numpy: crosses = min <= y <= max and dy != 0; xe = ux + (y-uy)*(vx-ux)/dy). */
static inline void edge(double ux, double uy, double vx, double vy, double y,
                        double *lo, double *hi) {
    double dy = vy - uy;
    if (dmin(uy, vy) <= y && y <= dmax(uy, vy) && dy != 0.0) {
        double xe = ux + (y - uy) * (vx - ux) / dy;
        *lo = dmin(*lo, xe);
        *hi = dmax(*hi, xe);
    }
}

static int run(const double *tri, Py_ssize_t m, double s0, double s1, double p, int64_t nx,
               const double *offs, Py_ssize_t k_n, Hits *h) {
    const double thr = 1e-12 * p * p;
    for (Py_ssize_t t = 0; t < m; t++) {
        const double *q = tri + 9 * t;
        double ax = q[0], ay = q[1], az = q[2], bx = q[3], by = q[4], bz = q[5];
        double cx = q[6], cy = q[7], cz = q[8];
        double det = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
        if (!(fabs(det) > thr)) continue;  /* vertical walls */
        double inv = 1.0 / det;
        double ex1 = (cx - ax) * inv, ey1 = (cy - ay) * inv;
        double ex2 = (bx - ax) * inv, ey2 = (by - ay) * inv;
        double c0 = ey1, c1 = -ex1, c2 = -(ax * ey1 - ay * ex1);
        double c3 = -ey2, c4 = ex2, c5 = -(ay * ex2 - ax * ey2);
        double dz1 = bz - az, dz2 = cz - az;
        double c6 = c0 * dz1 + c3 * dz2, c7 = c1 * dz1 + c4 * dz2;
        double c8 = (c2 * dz1 + c5 * dz2) + az;
        double sign = det > 0.0 ? 1.0 : -1.0;
        double ymin = dmin(dmin(ay, by), cy), ymax = dmax(dmax(ay, by), cy);
        for (Py_ssize_t k = 0; k < k_n; k++) {
            double u = offs[2 * k], v = offs[2 * k + 1];
            int64_t j0 = (int64_t)ceil((ymin - s1) / p - v);
            int64_t j1 = (int64_t)floor((ymax - s1) / p - v);
            for (int64_t cj = j0; cj <= j1; cj++) {
                double y = s1 + ((double)cj + v) * p;
                double lo = INFINITY, hi = -INFINITY;
                edge(ax, ay, bx, by, y, &lo, &hi);
                edge(bx, by, cx, cy, y, &lo, &hi);
                edge(cx, cy, ax, ay, y, &lo, &hi);
                if (!(isfinite(lo) && isfinite(hi))) continue;
                int64_t ci0 = (int64_t)ceil((lo - s0) / p - u) - 1;
                int64_t ci1 = (int64_t)floor((hi - s0) / p - u) + 1;
                double k1y = c1 * y, k4y = c4 * y;
                for (int64_t c = ci0; c <= ci1; c++) {
                    int64_t ci = c < 0 ? 0 : c;  /* np.clip: the maximum, then the minimum */
                    ci = ci > nx - 1 ? nx - 1 : ci;
                    double px = s0 + ((double)ci + u) * p;
                    double w1 = (c0 * px + k1y) + c2;
                    double w2 = (c3 * px + k4y) + c5;
                    if (!(w1 >= 0.0 && w2 >= 0.0 && w1 + w2 <= 1.0)) continue;
                    if (h->n == h->cap && hits_grow(h) < 0) return -1;
                    size_t n = h->n++;
                    h->i[n] = ci; h->j[n] = cj; h->x[n] = px; h->y[n] = y;
                    h->z[n] = (c6 * px + c7 * y) + c8; h->s[n] = sign;
                }
            }
        }
    }
    return 0;
}

static PyObject *cast(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer tb, ob;
    double s0, s1, p;
    long long nx;
    if (!PyArg_ParseTuple(args, "y*dddLy*", &tb, &s0, &s1, &p, &nx, &ob)) return NULL;
    PyObject *out = NULL;
    Hits *hp = &scratch;
    hp->n = 0;
    if (tb.len % (9 * (Py_ssize_t)sizeof(double)) || ob.len % (2 * (Py_ssize_t)sizeof(double))) {
        PyErr_SetString(PyExc_ValueError, "tri must be (m, 3, 3) and offsets (K, 2) float64");
        goto done;
    }
    int rc;
    Py_BEGIN_ALLOW_THREADS
    rc = run((const double *)tb.buf, tb.len / (9 * (Py_ssize_t)sizeof(double)), s0, s1, p,
             (int64_t)nx, (const double *)ob.buf, ob.len / (2 * (Py_ssize_t)sizeof(double)), hp);
    Py_END_ALLOW_THREADS
    if (rc < 0) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t n8 = (Py_ssize_t)(hp->n * 8);
    out = PyByteArray_FromStringAndSize(NULL, 6 * n8);
    if (out != NULL && n8) {
        char *o = PyByteArray_AS_STRING(out);
        memcpy(o, hp->i, n8); memcpy(o + n8, hp->j, n8); memcpy(o + 2 * n8, hp->x, n8);
        memcpy(o + 3 * n8, hp->y, n8); memcpy(o + 4 * n8, hp->z, n8);
        memcpy(o + 5 * n8, hp->s, n8);
    }
done:
    if (hp->cap > SCRATCH_KEPT) {
        free(hp->i); free(hp->j); free(hp->x); free(hp->y); free(hp->z); free(hp->s);
        *hp = (Hits){0};
    }
    PyBuffer_Release(&tb);
    PyBuffer_Release(&ob);
    return out;
}

static PyMethodDef methods[] = {
    {"cast", cast, METH_VARARGS,
     "cast(tri, shift0, shift1, pitch, nx, offsets) -> bytearray of i, j, x, y, z, sign"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_voxcast",
                                    "The voxel ray caster in C (see voxel._cast).", -1,
                                    methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__voxcast(void) { return PyModule_Create(&module); }
