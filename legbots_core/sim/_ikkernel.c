/* The 50 Hz leg IK of the controller in C (docs/ik.md, "The IK kernel").
 *
 * The same damped least squares as legbots_core.sim.legs.ik_batch, its test oracle:
 * for every leg of a group at once, (JᵀJ + λ²I) Δq = Jᵀe, the step clamped into the
 * IK ranges, a leg whose full step does not reduce its squared error tries half of
 * it and keeps its angles when neither helps; the group stops when every leg's error
 * is within the tolerance, when no leg improved, when no leg reduced its squared error
 * by the stall fraction, or after max_iter iterations. Groups (legs sharing a joint
 * count) run one after the other, each with its own stopping rule, as the Controller
 * called ik_batch once per group.
 *
 * Plain loops in a fixed summation order, libm sin and cos, a Gaussian elimination
 * with partial pivoting for the n x n system; built with strict floating point (no
 * contraction into fused multiply-adds, no fast-math; setup.py STRICT_FP), so the
 * numbers depend on the IEEE-754 operations written here, not on the BLAS or LAPACK
 * build numpy happens to link.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#define IK_MAX_DOF 8

typedef struct {
    PyObject_HEAD
    int n_legs;              /* legs in kernel order (groups concatenated) */
    int n_groups;
    int *group_start;        /* (n_groups + 1) leg offsets */
    int *leg;                /* (n_legs) row of the leg in the targets */
    int *dof;                /* (n_legs) joints of the leg */
    int *off;                /* (n_legs) first joint slot of the leg */
    Py_ssize_t *joint;       /* (n_slots) robot joint index of each slot */
    int n_slots;
    Py_ssize_t max_joint;    /* largest robot joint index + 1 */
    int max_leg;             /* largest targets row + 1 */
    double *origins;         /* (n_slots, 4, 4) joint origins, mm */
    double *tip;             /* (n_legs, 3) tips in their last link frames, mm */
    double *lower, *upper;   /* (n_slots) IK ranges, rad */
    double lam2, tol2, stall;
    int max_iter;
    /* work: the current state and the candidate of every leg */
    double *q, *axes, *org, *tips, *e, *err;
    double *cq, *caxes, *corg, *ctips, *ce, *cerr;
    char *better;
    void *block;             /* one allocation holding every array above */
} Kernel;

/* ---- arithmetic -------------------------------------------------------------- */

/* np.clip(x, lo, hi) for lo <= hi: np.maximum then np.minimum, NaN kept. */
static inline double clip(double x, double lo, double hi) {
    double y = x < lo ? lo : x;
    return y > hi ? hi : y;
}

/* Forward kinematics of one n-joint leg at q: joint axes (n, 3), joint origins (n, 3)
 * and the tip (3), base frame, mm. Rows 0-2 of the running 4x4 frame suffice (row i of
 * a product depends on row i of the left factor only). */
static void fk(const double *origins, const double *tip, const double *q, int n,
               double *axes, double *org, double *tip_out) {
    double t[12], u[12];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++) t[4 * i + j] = origins[4 * i + j];
    for (int k = 0; k < n; k++) {
        const double *o = origins + 16 * k;
        if (k) {
            for (int i = 0; i < 3; i++)
                for (int j = 0; j < 4; j++)
                    u[4 * i + j] = t[4 * i] * o[j] + t[4 * i + 1] * o[4 + j]
                                   + t[4 * i + 2] * o[8 + j] + t[4 * i + 3] * o[12 + j];
            memcpy(t, u, sizeof t);
        }
        /* right-multiplying by Rz(q): c0 <- c0 cos + c1 sin, c1 <- c1 cos - c0 sin */
        double c = cos(q[k]), s = sin(q[k]);
        for (int i = 0; i < 3; i++) {
            double c0 = t[4 * i], c1 = t[4 * i + 1];
            t[4 * i] = c0 * c + c1 * s;
            t[4 * i + 1] = c1 * c - c0 * s;
            axes[3 * k + i] = t[4 * i + 2];
            org[3 * k + i] = t[4 * i + 3];
        }
    }
    for (int i = 0; i < 3; i++)
        tip_out[i] = t[4 * i] * tip[0] + t[4 * i + 1] * tip[1] + t[4 * i + 2] * tip[2]
                     + t[4 * i + 3];
}

static inline double sq3(const double *e) { return e[0] * e[0] + e[1] * e[1] + e[2] * e[2]; }

/* x of a x = b, a (n, n) row-major, by Gaussian elimination with partial pivoting (the
 * first largest pivot, multipliers by the pivot's reciprocal as LU factorizations do).
 * a and b are overwritten. JᵀJ + λ²I is symmetric positive definite: never singular. */
static void solve(double *a, double *b, int n, double *x) {
    for (int k = 0; k < n; k++) {
        int p = k;
        double best = fabs(a[n * k + k]);
        for (int r = k + 1; r < n; r++) {
            double v = fabs(a[n * r + k]);
            if (v > best) { best = v; p = r; }
        }
        if (p != k) {
            for (int j = 0; j < n; j++) {
                double tmp = a[n * k + j]; a[n * k + j] = a[n * p + j]; a[n * p + j] = tmp;
            }
            double tmp = b[k]; b[k] = b[p]; b[p] = tmp;
        }
        double inv = 1.0 / a[n * k + k];
        for (int r = k + 1; r < n; r++) {
            double f = a[n * r + k] * inv;
            for (int j = k + 1; j < n; j++) a[n * r + j] -= f * a[n * k + j];
            b[r] -= f * b[k];
        }
    }
    for (int k = n - 1; k >= 0; k--) {
        double s = b[k];
        for (int j = k + 1; j < n; j++) s -= a[n * k + j] * x[j];
        x[k] = s / a[n * k + k];
    }
}

/* The damped least-squares step of one leg: J's columns z_k x (tip - o_k). */
static void dls_step(const double *axes, const double *org, const double *tip,
                     const double *e, int n, double lam2, double *step) {
    double jac[IK_MAX_DOF][3], a[IK_MAX_DOF * IK_MAX_DOF], b[IK_MAX_DOF];
    for (int k = 0; k < n; k++) {
        const double *z = axes + 3 * k;
        double r0 = tip[0] - org[3 * k], r1 = tip[1] - org[3 * k + 1],
               r2 = tip[2] - org[3 * k + 2];
        jac[k][0] = z[1] * r2 - z[2] * r1;
        jac[k][1] = z[2] * r0 - z[0] * r2;
        jac[k][2] = z[0] * r1 - z[1] * r0;
    }
    for (int k = 0; k < n; k++) {
        for (int m = 0; m < n; m++)
            a[n * k + m] = jac[k][0] * jac[m][0] + jac[k][1] * jac[m][1]
                           + jac[k][2] * jac[m][2];
        a[n * k + k] += lam2;
        b[k] = jac[k][0] * e[0] + jac[k][1] * e[1] + jac[k][2] * e[2];
    }
    solve(a, b, n, step);
}

/* ---- the iteration ----------------------------------------------------------- */

/* One group, legs [l0, l1): reads the warm start from q_robot, writes the angles back.
 * Returns the number of iterations that computed a step. */
static int run_group(Kernel *K, int l0, int l1, double *q_robot, const double *targets,
                     int max_iter) {
    for (int l = l0; l < l1; l++) {
        int n = K->dof[l], o = K->off[l];
        for (int k = 0; k < n; k++)
            K->q[o + k] = clip(q_robot[K->joint[o + k]], K->lower[o + k], K->upper[o + k]);
        fk(K->origins + 16 * o, K->tip + 3 * l, K->q + o, n, K->axes + 3 * o, K->org + 3 * o,
           K->tips + 3 * l);
        const double *tg = targets + 3 * K->leg[l];
        for (int i = 0; i < 3; i++) K->e[3 * l + i] = tg[i] - K->tips[3 * l + i];
        K->err[l] = sq3(K->e + 3 * l);
    }
    int it = 0;
    for (; it < max_iter; it++) {
        int done = 1;  /* np.max(err) <= tol²: false when any is NaN */
        for (int l = l0; l < l1; l++)
            if (!(K->err[l] <= K->tol2)) { done = 0; break; }
        if (done) break;
        int any_better = 0, all_stalled = 1;
        for (int l = l0; l < l1; l++) {
            int n = K->dof[l], o = K->off[l];
            const double *tg = targets + 3 * K->leg[l];
            const double *lo = K->lower + o, *hi = K->upper + o, *q = K->q + o;
            double step[IK_MAX_DOF];
            dls_step(K->axes + 3 * o, K->org + 3 * o, K->tips + 3 * l, K->e + 3 * l, n, K->lam2,
                     step);
            double *cq = K->cq + o, *ct = K->ctips + 3 * l, *ce = K->ce + 3 * l;
            for (int k = 0; k < n; k++) cq[k] = clip(q[k] + step[k], lo[k], hi[k]);
            fk(K->origins + 16 * o, K->tip + 3 * l, cq, n, K->caxes + 3 * o, K->corg + 3 * o,
               ct);
            for (int i = 0; i < 3; i++) ce[i] = tg[i] - ct[i];
            K->cerr[l] = sq3(ce);
            int better = K->cerr[l] < K->err[l];
            if (!better) {  /* the half step */
                double hq[IK_MAX_DOF], ha[3 * IK_MAX_DOF], ho[3 * IK_MAX_DOF], ht[3], he[3];
                for (int k = 0; k < n; k++) hq[k] = clip(q[k] + 0.5 * step[k], lo[k], hi[k]);
                fk(K->origins + 16 * o, K->tip + 3 * l, hq, n, ha, ho, ht);
                for (int i = 0; i < 3; i++) he[i] = tg[i] - ht[i];
                double herr = sq3(he);
                if (herr < K->err[l]) {
                    memcpy(cq, hq, sizeof(double) * (size_t)n);
                    memcpy(K->caxes + 3 * o, ha, sizeof(double) * 3 * (size_t)n);
                    memcpy(K->corg + 3 * o, ho, sizeof(double) * 3 * (size_t)n);
                    memcpy(ct, ht, sizeof ht);
                    memcpy(ce, he, sizeof he);
                    K->cerr[l] = herr;
                    better = 1;
                }
            }
            K->better[l] = (char)better;
            any_better |= better;
            if (!(K->err[l] - K->cerr[l] <= K->stall * K->err[l])) all_stalled = 0;
        }
        int stop = !any_better || all_stalled;
        for (int l = l0; l < l1; l++) {
            if (!K->better[l]) continue;
            int n = K->dof[l], o = K->off[l];
            memcpy(K->q + o, K->cq + o, sizeof(double) * (size_t)n);
            if (stop) continue;
            memcpy(K->axes + 3 * o, K->caxes + 3 * o, sizeof(double) * 3 * (size_t)n);
            memcpy(K->org + 3 * o, K->corg + 3 * o, sizeof(double) * 3 * (size_t)n);
            memcpy(K->tips + 3 * l, K->ctips + 3 * l, sizeof(double) * 3);
            memcpy(K->e + 3 * l, K->ce + 3 * l, sizeof(double) * 3);
            K->err[l] = K->cerr[l];
        }
        if (stop) { it++; break; }
    }
    for (int l = l0; l < l1; l++)
        for (int k = 0; k < K->dof[l]; k++)
            q_robot[K->joint[K->off[l] + k]] = K->q[K->off[l] + k];
    return it;
}

/* ---- the Python type --------------------------------------------------------- */

static int get_buffer(PyObject *obj, Py_buffer *view, const char *name, char kind, int ndim,
                      int writable) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: a C-contiguous%s buffer expected", name,
                     writable ? " writable" : "");
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    int ok;
    if (kind == 'd')
        ok = f[0] == 'd' && f[1] == 0 && view->itemsize == 8;
    else /* a signed integer of 8 bytes */
        ok = (f[0] == 'q' || f[0] == 'l' || f[0] == 'n') && f[1] == 0 && view->itemsize == 8;
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s: a %s array expected (buffer format %s)", name,
                     kind == 'd' ? "float64" : "int64", view->format ? view->format : "B");
        PyBuffer_Release(view);
        return -1;
    }
    if (view->ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s: a %d-d array expected, got %d-d", name, ndim,
                     view->ndim);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static void Kernel_dealloc(Kernel *self) {
    PyMem_Free(self->block);
    PyMem_Free(self->group_start);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Kernel_init(Kernel *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"origins", "tip", "lower", "upper", "joints", "dof", "legs",
                             "groups", "damping_mm", "tol_mm", "max_iter", "stall", NULL};
    PyObject *objs[8];
    double damping = 1.0, tol = 1e-3, stall = 0.01;
    int max_iter = 10;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOO|ddid", kwlist, &objs[0], &objs[1],
                                     &objs[2], &objs[3], &objs[4], &objs[5], &objs[6],
                                     &objs[7], &damping, &tol, &max_iter, &stall))
        return -1;
    if (self->block) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is initialized once");
        return -1;
    }
    static const char *names[] = {"origins", "tip", "lower", "upper", "joints", "dof", "legs",
                                  "groups"};
    static const char kinds[] = {'d', 'd', 'd', 'd', 'i', 'i', 'i', 'i'};
    static const int ndims[] = {3, 2, 1, 1, 1, 1, 1, 1};
    Py_buffer v[8];
    int got = 0, rc = -1;
    for (; got < 8; got++)
        if (get_buffer(objs[got], &v[got], names[got], kinds[got], ndims[got], 0) < 0) goto end;
    Py_ssize_t n_slots = v[0].shape[0], n_legs = v[1].shape[0];
    if (v[0].shape[1] != 4 || v[0].shape[2] != 4 || v[1].shape[1] != 3
        || v[2].shape[0] != n_slots || v[3].shape[0] != n_slots || v[4].shape[0] != n_slots
        || v[5].shape[0] != n_legs || v[6].shape[0] != n_legs || v[7].shape[0] < 1
        || n_slots > INT32_MAX || n_legs > INT32_MAX) {
        PyErr_SetString(PyExc_ValueError, "inconsistent shapes: origins (J, 4, 4), tip (L, 3), "
                        "lower, upper, joints (J,), dof, legs (L,), groups (G + 1,)");
        goto end;
    }
    if (!(damping >= 0.0) || !(tol >= 0.0) || !(stall >= 0.0) || max_iter < 0) {
        PyErr_SetString(PyExc_ValueError, "damping_mm, tol_mm, stall, max_iter must be >= 0");
        goto end;
    }
    const int64_t *joints = v[4].buf, *dof = v[5].buf, *legs = v[6].buf, *groups = v[7].buf;
    Py_ssize_t n_groups = v[7].shape[0] - 1, slots = 0;
    for (Py_ssize_t l = 0; l < n_legs; l++) {
        if (dof[l] < 1 || dof[l] > IK_MAX_DOF) {
            PyErr_Format(PyExc_ValueError, "leg %zd has %lld joints (1 to %d supported)", l,
                         (long long)dof[l], IK_MAX_DOF);
            goto end;
        }
        if (legs[l] < 0 || legs[l] >= INT32_MAX) {
            PyErr_SetString(PyExc_ValueError, "legs: target row out of range");
            goto end;
        }
        slots += dof[l];
    }
    if (slots != n_slots) {
        PyErr_SetString(PyExc_ValueError, "the legs' joint counts do not add up to J");
        goto end;
    }
    if (groups[0] != 0 || groups[n_groups] != n_legs) {
        PyErr_SetString(PyExc_ValueError, "groups must run from 0 to L");
        goto end;
    }
    for (Py_ssize_t g = 0; g < n_groups; g++)
        if (groups[g + 1] < groups[g]) {
            PyErr_SetString(PyExc_ValueError, "groups must not decrease");
            goto end;
        }
    for (Py_ssize_t j = 0; j < n_slots; j++)
        if (joints[j] < 0 || joints[j] >= PY_SSIZE_T_MAX / 8) {
            PyErr_SetString(PyExc_ValueError, "joints: index out of range");
            goto end;
        }
    size_t nd = (size_t)n_slots * (16 + 2 + 1 + 3 + 3 + 1 + 3 + 3)
                + (size_t)n_legs * (3 + 3 + 1 + 3 + 3 + 1 + 3);
    size_t bytes = nd * sizeof(double) + (size_t)n_slots * sizeof(Py_ssize_t)
                   + (size_t)n_legs * (3 * sizeof(int) + 1) + 16;
    self->block = PyMem_Calloc(1, bytes);
    self->group_start = PyMem_Calloc((size_t)n_groups + 1, sizeof(int));
    if (!self->block || !self->group_start) { PyErr_NoMemory(); goto end; }
    double *d = self->block;
#define TAKE(field, count) do { self->field = d; d += (count); } while (0)
    TAKE(origins, 16 * n_slots); TAKE(lower, n_slots); TAKE(upper, n_slots);
    TAKE(q, n_slots); TAKE(axes, 3 * n_slots); TAKE(org, 3 * n_slots);
    TAKE(cq, n_slots); TAKE(caxes, 3 * n_slots); TAKE(corg, 3 * n_slots);
    TAKE(tip, 3 * n_legs); TAKE(tips, 3 * n_legs); TAKE(e, 3 * n_legs); TAKE(err, n_legs);
    TAKE(ctips, 3 * n_legs); TAKE(ce, 3 * n_legs); TAKE(cerr, n_legs);
#undef TAKE
    self->joint = (Py_ssize_t *)d;
    int *ip = (int *)(self->joint + n_slots);
    self->leg = ip; self->dof = ip + n_legs; self->off = ip + 2 * n_legs;
    self->better = (char *)(ip + 3 * n_legs);
    memcpy(self->origins, v[0].buf, sizeof(double) * 16 * (size_t)n_slots);
    memcpy(self->tip, v[1].buf, sizeof(double) * 3 * (size_t)n_legs);
    memcpy(self->lower, v[2].buf, sizeof(double) * (size_t)n_slots);
    memcpy(self->upper, v[3].buf, sizeof(double) * (size_t)n_slots);
    self->max_joint = 0;
    for (Py_ssize_t j = 0; j < n_slots; j++) {
        if (!(self->lower[j] <= self->upper[j])) {
            PyErr_SetString(PyExc_ValueError, "lower must not exceed upper");
            goto end;
        }
        self->joint[j] = (Py_ssize_t)joints[j];
        if (joints[j] + 1 > self->max_joint) self->max_joint = (Py_ssize_t)joints[j] + 1;
    }
    self->max_leg = 0;
    int o = 0;
    for (Py_ssize_t l = 0; l < n_legs; l++) {
        self->leg[l] = (int)legs[l];
        self->dof[l] = (int)dof[l];
        self->off[l] = o;
        o += (int)dof[l];
        if (self->leg[l] + 1 > self->max_leg) self->max_leg = self->leg[l] + 1;
    }
    for (Py_ssize_t g = 0; g <= n_groups; g++) self->group_start[g] = (int)groups[g];
    self->n_legs = (int)n_legs;
    self->n_slots = (int)n_slots;
    self->n_groups = (int)n_groups;
    self->lam2 = damping * damping;
    self->tol2 = tol * tol;
    self->stall = stall;
    self->max_iter = max_iter;
    rc = 0;
end:
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    if (rc < 0) {  /* not initialized: solve refuses, a second __init__ may try again */
        PyMem_Free(self->block);
        PyMem_Free(self->group_start);
        self->block = NULL;
        self->group_start = NULL;
    }
    return rc;
}

static PyObject *Kernel_solve(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs < 2 || nargs > 3) {
        PyErr_SetString(PyExc_TypeError, "solve(q, targets[, max_iter])");
        return NULL;
    }
    if (!self->block) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel not initialized");
        return NULL;
    }
    int max_iter = self->max_iter;
    if (nargs == 3) {
        long m = PyLong_AsLong(args[2]);
        if (m == -1 && PyErr_Occurred()) return NULL;
        if (m < 0 || m > INT32_MAX) {
            PyErr_SetString(PyExc_ValueError, "max_iter must be >= 0");
            return NULL;
        }
        max_iter = (int)m;
    }
    Py_buffer qv, tv;
    if (get_buffer(args[0], &qv, "q", 'd', 1, 1) < 0) return NULL;
    if (get_buffer(args[1], &tv, "targets", 'd', 2, 0) < 0) {
        PyBuffer_Release(&qv);
        return NULL;
    }
    PyObject *res = NULL;
    if (qv.shape[0] < self->max_joint || tv.shape[0] < self->max_leg || tv.shape[1] != 3) {
        PyErr_Format(PyExc_ValueError, "q needs at least %zd joints and targets (%d, 3) rows",
                     self->max_joint, self->max_leg);
    } else if ((char *)qv.buf < (char *)tv.buf + tv.len
               && (char *)tv.buf < (char *)qv.buf + qv.len) {
        /* q is written after each group, the next group would read changed targets */
        PyErr_SetString(PyExc_ValueError, "q and targets must not share memory");
    } else {
        long total = 0;
        for (int g = 0; g < self->n_groups; g++)
            total += run_group(self, self->group_start[g], self->group_start[g + 1], qv.buf,
                               tv.buf, max_iter);
        res = PyLong_FromLong(total);
    }
    PyBuffer_Release(&tv);
    PyBuffer_Release(&qv);
    return res;
}

static PyMethodDef Kernel_methods[] = {
    {"solve", (PyCFunction)(void (*)(void))Kernel_solve, METH_FASTCALL,
     "solve(q, targets[, max_iter]) -> iterations\n\n"
     "Run the IK on every group, warm-started from and writing into q (robot joints,\n"
     "float64, in place); targets (robot legs, 3) mm. Returns the iterations run,\n"
     "summed over the groups."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "legbots_core.sim._ikkernel.Kernel",
    .tp_basicsize = sizeof(Kernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The damped least-squares IK of legbots_core.sim.legs on fixed legs "
              "(docs/ik.md).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_methods = Kernel_methods,
};

/* ---- the gait's foot targets ----------------------------------------------- */

/* legbots_core.gait.foot_targets on fixed per-gait constants (gait._plan) and rest tips,
 * the same IEEE operations in the same order, so the same numbers bit for bit: the
 * Controller runs it at every tick before the IK. */
typedef struct {
    PyObject_HEAD
    int n_legs;
    double knot[4], inv_h[3], coef[3][4][2];  /* knot phases, 1/segment, [step, rise] */
    double freq_hz, z_mm;
    double *offsets, *rx, *ry;                /* (n_legs) leg phases, x·tip_x, y·tip_y */
} Feet;

/* np.mod(x, 1.0): fmod, then the sign of the divisor; a zero is +0. */
static inline double mod1(double x) {
    double m = fmod(x, 1.0);
    if (m != 0.0) {
        if (m < 0.0) m += 1.0;
    } else {
        m = copysign(0.0, 1.0);
    }
    return m;
}

static void Feet_dealloc(Feet *self) {
    PyMem_Free(self->offsets);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Feet_init(Feet *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"knot_phase", "inv_h", "coef", "offsets", "rx", "ry", "freq_hz",
                             "z_mm", NULL};
    PyObject *objs[6];
    double freq, z;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOdd", kwlist, &objs[0], &objs[1],
                                     &objs[2], &objs[3], &objs[4], &objs[5], &freq, &z))
        return -1;
    if (self->offsets) {
        PyErr_SetString(PyExc_RuntimeError, "Feet is initialized once");
        return -1;
    }
    static const char *names[] = {"knot_phase", "inv_h", "coef", "offsets", "rx", "ry"};
    static const int ndims[] = {1, 1, 3, 1, 1, 1};
    Py_buffer v[6];
    int got = 0, rc = -1;
    for (; got < 6; got++)
        if (get_buffer(objs[got], &v[got], names[got], 'd', ndims[got], 0) < 0) goto end;
    Py_ssize_t n = v[3].shape[0];
    if (v[0].shape[0] != 4 || v[1].shape[0] != 3 || v[2].shape[0] != 3 || v[2].shape[1] != 4
        || v[2].shape[2] != 2 || v[4].shape[0] != n || v[5].shape[0] != n || n < 1
        || n > INT32_MAX / 4) {
        PyErr_SetString(PyExc_ValueError, "inconsistent shapes: knot_phase (4,), inv_h (3,), "
                        "coef (3, 4, 2), offsets, rx, ry (n,)");
        goto end;
    }
    const double *knot = v[0].buf;
    for (int k = 0; k < 3; k++)
        if (!(knot[k] <= knot[k + 1])) {
            PyErr_SetString(PyExc_ValueError, "knot_phase must be sorted");
            goto end;
        }
    self->offsets = PyMem_Calloc(3 * (size_t)n, sizeof(double));
    if (!self->offsets) { PyErr_NoMemory(); goto end; }
    self->rx = self->offsets + n;
    self->ry = self->rx + n;
    memcpy(self->knot, v[0].buf, sizeof self->knot);
    memcpy(self->inv_h, v[1].buf, sizeof self->inv_h);
    memcpy(self->coef, v[2].buf, sizeof self->coef);
    memcpy(self->offsets, v[3].buf, sizeof(double) * (size_t)n);
    memcpy(self->rx, v[4].buf, sizeof(double) * (size_t)n);
    memcpy(self->ry, v[5].buf, sizeof(double) * (size_t)n);
    self->n_legs = (int)n;
    self->freq_hz = freq;
    self->z_mm = z;
    rc = 0;
end:
    for (int i = 0; i < got; i++) PyBuffer_Release(&v[i]);
    return rc;
}

static PyObject *Feet_at(Feet *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "at(out, t_s, dx_mm, dy_mm, dtheta_rad)");
        return NULL;
    }
    if (!self->offsets) {
        PyErr_SetString(PyExc_RuntimeError, "Feet not initialized");
        return NULL;
    }
    double a[4];
    for (int k = 0; k < 4; k++) {
        a[k] = PyFloat_AsDouble(args[k + 1]);
        if (a[k] == -1.0 && PyErr_Occurred()) return NULL;
    }
    double t = a[0], dx = a[1], dy = a[2], dth = a[3];
    Py_buffer ov;
    if (get_buffer(args[0], &ov, "out", 'd', 2, 1) < 0) return NULL;
    if (ov.shape[0] != self->n_legs || ov.shape[1] != 3) {
        PyErr_Format(PyExc_ValueError, "out must be (%d, 3)", self->n_legs);
        PyBuffer_Release(&ov);
        return NULL;
    }
    double *out = ov.buf, ft = self->freq_hz * t;
    for (int l = 0; l < self->n_legs; l++) {
        double ph = mod1(self->offsets[l] + ft);
        /* np.searchsorted(knot, ph, side="right") - 1, capped at 2 (NaN sorts last);
         * a phase below the first knot indexes from the end, as numpy's -1 does */
        int i = -1;
        if (isnan(ph)) i = 3;
        else
            while (i < 3 && self->knot[i + 1] <= ph) i++;
        if (i > 2) i = 2;
        int ik = i < 0 ? i + 4 : i, is = i < 0 ? i + 3 : i;
        double u = (ph - self->knot[ik]) * self->inv_h[is];
        const double (*c)[2] = self->coef[is];
        double step = ((c[3][0] * u + c[2][0]) * u + c[1][0]) * u + c[0][0];
        double rise = ((c[3][1] * u + c[2][1]) * u + c[1][1]) * u + c[0][1];
        double ang = step * dth, co = cos(ang), si = sin(ang);
        double rx = self->rx[l], ry = self->ry[l];
        out[3 * l] = co * rx - si * ry + step * dx;
        out[3 * l + 1] = si * rx + co * ry + step * dy;
        out[3 * l + 2] = rise - self->z_mm;
    }
    PyBuffer_Release(&ov);
    Py_RETURN_NONE;
}

static PyMethodDef Feet_methods[] = {
    {"at", (PyCFunction)(void (*)(void))Feet_at, METH_FASTCALL,
     "at(out, t_s, dx_mm, dy_mm, dtheta_rad) -> None\n\n"
     "gait.foot_targets at t_s with the steering (dx, dy, dtheta) into out (legs, 3), mm."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject FeetType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "legbots_core.sim._ikkernel.Feet",
    .tp_basicsize = sizeof(Feet),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "legbots_core.gait.foot_targets of one gait and robot, compiled (docs/ik.md).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Feet_init,
    .tp_dealloc = (destructor)Feet_dealloc,
    .tp_methods = Feet_methods,
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "_ikkernel",
    "The controller's damped least-squares leg IK in C (docs/ik.md).", -1, NULL,
    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__ikkernel(void) {
    if (PyType_Ready(&KernelType) < 0 || PyType_Ready(&FeetType) < 0) return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (!m) return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&FeetType);
    if (PyModule_AddObject(m, "Feet", (PyObject *)&FeetType) < 0) {
        Py_DECREF(&FeetType);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "MAX_DOF", IK_MAX_DOF) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
