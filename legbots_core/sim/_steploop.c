/* The 1 ms step loop of an episode in C (docs/sim-speed.md).
 *
 * One call of Loop.run does what legbots_core.sim.episode.simulate's inner loop does in
 * Python for one controller tick, step after step:
 *
 *     read the actuated joint angles        (pybullet.getJointStates)
 *     the servo model                       (legbots_core.servo.ServoBank.step)
 *     apply the torques                     (pybullet.setJointMotorControlArray, TORQUE_CONTROL)
 *     step                                  (pybullet.stepSimulation)
 *     sum the contact normal forces         (World.contact_normals, getContactPoints(bodyA))
 *     c_impulse += (self_n + ground_n) * dt
 *
 * It talks to the physics client pybullet already holds through Bullet's C client API,
 * the b3* functions pybullet's extension exports, making the same calls in the same
 * order with the same arguments as pybullet.c's functions above, so Bullet computes the
 * same numbers. The servo model repeats ServoBank.step's operations one by one in the
 * same order (the build keeps floating point strict: no FMA contraction, no fast-math),
 * so the torques, the energy and the contact sums are bit-identical to the Python loop.
 *
 * Nothing here links against pybullet: bind() finds the b3* functions with dlsym in the
 * already loaded extension, and the table of client handles (pybullet.c's static
 * sPhysicsClients1) at an address the Python side reads from the extension's ELF symbol
 * table. Every status Bullet returns is checked; anything unexpected raises LoopError
 * (the Python side falls back to its own loop before the first step, and raises a
 * LegbotsError after it), never a crash or silence.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* ---- Bullet's C client API, as declared in bullet3's examples/SharedMemory/
 * PhysicsClientC_API.h and SharedMemoryPublic.h (pybullet 3.2.x). The handles are
 * opaque pointers; only the structs read here are declared, with their layout checked. */
typedef struct b3PhysicsClientHandle__ *b3PhysicsClientHandle;
typedef struct b3SharedMemoryCommandHandle__ *b3SharedMemoryCommandHandle;
typedef struct b3SharedMemoryStatusHandle__ *b3SharedMemoryStatusHandle;

struct b3JointSensorState {
    double m_jointPosition;
    double m_jointVelocity;
    double m_jointForceTorque[6];
    double m_jointMotorTorque;
};
_Static_assert(sizeof(struct b3JointSensorState) == 72, "b3JointSensorState layout");
_Static_assert(offsetof(struct b3JointSensorState, m_jointPosition) == 0, "m_jointPosition");
_Static_assert(offsetof(struct b3JointSensorState, m_jointMotorTorque) == 64, "m_jointMotorTorque");

struct b3ContactPointData {
    int m_contactFlags;
    int m_bodyUniqueIdA;
    int m_bodyUniqueIdB;
    int m_linkIndexA;
    int m_linkIndexB;
    double m_positionOnAInWS[3];
    double m_positionOnBInWS[3];
    double m_contactNormalOnBInWS[3];
    double m_contactDistance;
    double m_normalForce;
    double m_linearFrictionForce1;
    double m_linearFrictionForce2;
    double m_linearFrictionDirection1[3];
    double m_linearFrictionDirection2[3];
};
_Static_assert(sizeof(struct b3ContactPointData) == 176, "b3ContactPointData layout");
_Static_assert(offsetof(struct b3ContactPointData, m_bodyUniqueIdB) == 8, "m_bodyUniqueIdB");
_Static_assert(offsetof(struct b3ContactPointData, m_linkIndexA) == 12, "m_linkIndexA");
_Static_assert(offsetof(struct b3ContactPointData, m_positionOnAInWS) == 24, "m_positionOnAInWS");
_Static_assert(offsetof(struct b3ContactPointData, m_normalForce) == 104, "m_normalForce");

struct b3ContactInformation {
    int m_numContactPoints;
    struct b3ContactPointData *m_contactPointData;
};
_Static_assert(sizeof(struct b3ContactInformation) == 16, "b3ContactInformation layout");
_Static_assert(offsetof(struct b3ContactInformation, m_contactPointData) == 8,
               "m_contactPointData");

/* enum EnumSharedMemoryServerStatus and the control modes (SharedMemoryPublic.h). */
#define CMD_ACTUAL_STATE_UPDATE_COMPLETED 21
#define CMD_DESIRED_STATE_RECEIVED_COMPLETED 25
#define CMD_STEP_FORWARD_SIMULATION_COMPLETED 26
#define CMD_CONTACT_POINT_INFORMATION_COMPLETED 39
#define CONTROL_MODE_TORQUE 1

typedef struct {
    int (*CanSubmitCommand)(b3PhysicsClientHandle);
    b3SharedMemoryStatusHandle (*SubmitClientCommandAndWaitStatus)(b3PhysicsClientHandle,
                                                                   b3SharedMemoryCommandHandle);
    int (*GetStatusType)(b3SharedMemoryStatusHandle);
    int (*GetNumBodies)(b3PhysicsClientHandle);
    int (*GetNumJoints)(b3PhysicsClientHandle, int);
    b3SharedMemoryCommandHandle (*RequestActualStateCommandInit)(b3PhysicsClientHandle, int);
    int (*GetJointState)(b3PhysicsClientHandle, b3SharedMemoryStatusHandle, int,
                         struct b3JointSensorState *);
    b3SharedMemoryCommandHandle (*JointControlCommandInit2)(b3PhysicsClientHandle, int, int);
    int (*JointControlSetDesiredForceTorque)(b3SharedMemoryCommandHandle, int, double);
    b3SharedMemoryCommandHandle (*InitStepSimulationCommand)(b3PhysicsClientHandle);
    b3SharedMemoryCommandHandle (*InitRequestContactPointInformation)(b3PhysicsClientHandle);
    void (*SetContactFilterBodyA)(b3SharedMemoryCommandHandle, int);
    void (*GetContactPointInformation)(b3PhysicsClientHandle, struct b3ContactInformation *);
} Api;

static Api api;
static int api_bound = 0;
static b3PhysicsClientHandle *client_table = NULL; /* pybullet.c's sPhysicsClients1 */
static Py_ssize_t client_table_len = 0;
static PyObject *LoopError = NULL;

/* ---- bind(path, table_offset, table_bytes, probe, probe_offset) ------------------ */

static PyObject *steploop_bind(PyObject *self, PyObject *args) {
    (void)self;
    const char *path, *probe;
    unsigned long long table_offset, table_bytes, probe_offset;
    if (!PyArg_ParseTuple(args, "sKKsK", &path, &table_offset, &table_bytes, &probe,
                          &probe_offset))
        return NULL;
    /* The extension pybullet already loaded (RTLD_NOLOAD: never a second copy). */
    void *lib = dlopen(path, RTLD_NOW | RTLD_NOLOAD);
    if (lib == NULL) {
        PyErr_Format(LoopError, "pybullet's extension is not loaded: %s", dlerror());
        return NULL;
    }
    Api a;
#define BIND(field, name)                                                        \
    do {                                                                         \
        *(void **)(&a.field) = dlsym(lib, name);                                 \
        if (a.field == NULL) {                                                   \
            dlclose(lib);                                                        \
            PyErr_Format(LoopError, "pybullet's extension lacks %s", name);      \
            return NULL;                                                         \
        }                                                                        \
    } while (0)
    BIND(CanSubmitCommand, "b3CanSubmitCommand");
    BIND(SubmitClientCommandAndWaitStatus, "b3SubmitClientCommandAndWaitStatus");
    BIND(GetStatusType, "b3GetStatusType");
    BIND(GetNumBodies, "b3GetNumBodies");
    BIND(GetNumJoints, "b3GetNumJoints");
    BIND(RequestActualStateCommandInit, "b3RequestActualStateCommandInit");
    BIND(GetJointState, "b3GetJointState");
    BIND(JointControlCommandInit2, "b3JointControlCommandInit2");
    BIND(JointControlSetDesiredForceTorque, "b3JointControlSetDesiredForceTorque");
    BIND(InitStepSimulationCommand, "b3InitStepSimulationCommand");
    BIND(InitRequestContactPointInformation, "b3InitRequestContactPointInformation");
    BIND(SetContactFilterBodyA, "b3SetContactFilterBodyA");
    BIND(GetContactPointInformation, "b3GetContactPointInformation");
#undef BIND
    /* The load base: the probe symbol's run-time address less its ELF value must be the
     * base dladdr reports, or the table's ELF value cannot be trusted either. */
    void *probe_addr = dlsym(lib, probe);
    Dl_info info;
    if (probe_addr == NULL || dladdr(probe_addr, &info) == 0 || info.dli_fbase == NULL) {
        dlclose(lib);
        PyErr_Format(LoopError, "cannot locate %s in pybullet's extension", probe);
        return NULL;
    }
    char *base = (char *)info.dli_fbase;
    if ((char *)probe_addr != base + probe_offset) {
        dlclose(lib);
        PyErr_Format(LoopError, "%s is not at the load base + its ELF value", probe);
        return NULL;
    }
    if (table_bytes == 0 || table_bytes % sizeof(b3PhysicsClientHandle) != 0) {
        dlclose(lib);
        PyErr_SetString(LoopError, "the client table's size is not a whole number of handles");
        return NULL;
    }
    /* lib stays open on purpose: the functions are used for the life of the process. */
    api = a;
    client_table = (b3PhysicsClientHandle *)(base + table_offset);
    client_table_len = (Py_ssize_t)(table_bytes / sizeof(b3PhysicsClientHandle));
    api_bound = 1;
    Py_RETURN_NONE;
}

/* The client handle of a pybullet client id, checked the way pybullet.c's
 * getPhysicsClient checks it (but never disconnecting anything): NULL + LoopError. */
static b3PhysicsClientHandle client_handle(int client) {
    if (!api_bound) {
        PyErr_SetString(LoopError, "bind() was not called");
        return NULL;
    }
    if (client < 0 || client >= client_table_len) {
        PyErr_Format(LoopError, "client id %d out of range", client);
        return NULL;
    }
    b3PhysicsClientHandle h = client_table[client];
    if (h == NULL) {
        PyErr_Format(LoopError, "client %d is not connected", client);
        return NULL;
    }
    if (!api.CanSubmitCommand(h)) {
        PyErr_Format(LoopError, "client %d cannot take a command", client);
        return NULL;
    }
    return h;
}

/* counts(client, body) -> (number of bodies, number of joints of body), through the C
 * API: the Python side compares them with pybullet's own answers. */
static PyObject *steploop_counts(PyObject *self, PyObject *args) {
    (void)self;
    int client, body;
    if (!PyArg_ParseTuple(args, "ii", &client, &body)) return NULL;
    b3PhysicsClientHandle h = client_handle(client);
    if (h == NULL) return NULL;
    return Py_BuildValue("(ii)", api.GetNumBodies(h), api.GetNumJoints(h, body));
}

/* ---- the servo model: ServoBank.step, operation by operation -------------------- */

typedef struct {
    double keep, fresh, gain, wmax, wmin, slope, tmax, kd;
    int brake_on_torque;
} Servo;

/* np.minimum / np.maximum: a NaN in either operand wins (the first if both); otherwise
 * the comparison picks, and on a tie (±0) the second operand, as numpy's loops do. */
static inline double np_minimum(double a, double b) {
    if (isnan(a)) return a;
    if (isnan(b)) return b;
    return a < b ? a : b;
}
static inline double np_maximum(double a, double b) {
    if (isnan(a)) return a;
    if (isnan(b)) return b;
    return a > b ? a : b;
}
/* np.sign: NaN stays NaN, ±0 gives +0. */
static inline double np_sign(double x) {
    if (x > 0.0) return 1.0;
    if (x < 0.0) return -1.0;
    if (x == 0.0) return 0.0;
    return x;
}

/* One step for n joints, in place on omega, prev and abs_sum; torques into tau. */
static void servo_step(const Servo *s, Py_ssize_t n, const double *theta, const double *target,
                       double *omega, double *prev, double *abs_sum, double *tau) {
    for (Py_ssize_t i = 0; i < n; i++) {
        /* 1. ω ← a·ω + ((1 − a)/Δt)·(θ − θ_prev) ; θ_prev ← θ */
        double tmp = theta[i] - prev[i];
        tmp = tmp * s->fresh;
        double w = omega[i] * s->keep;
        w = w + tmp;
        omega[i] = w;
        prev[i] = theta[i];
        /* 2. ω* = clamp(K·(θ* − θ), ±ω_max) */
        double ws = target[i] - theta[i];
        ws = ws * s->gain;
        ws = np_minimum(ws, s->wmax);
        ws = np_maximum(ws, s->wmin);
        /* 3. τ_lim = max(τ_max − (τ_max/ω_max)·max(sign(drive)·ω, 0), 0) */
        double d = ws - w;
        tmp = np_sign(s->brake_on_torque ? d : ws);
        tmp = tmp * w;
        tmp = np_maximum(tmp, 0.0);
        tmp = tmp * s->slope;
        double lim = s->tmax - tmp;
        lim = np_maximum(lim, 0.0);
        /* 4. τ = copysign(min(k_d·|ω* − ω|, τ_lim), ω* − ω) ; 5. Σ|τ| */
        double t = fabs(d);
        t = t * s->kd;
        t = np_minimum(t, lim);
        abs_sum[i] = abs_sum[i] + t;
        tau[i] = copysign(t, d);
    }
}

/* ---- buffers ---------------------------------------------------------------------- */

/* A C-contiguous float64 vector of length n (writable if asked): 0 on success. */
static int get_vector(PyObject *obj, Py_buffer *view, Py_ssize_t n, int writable,
                      const char *what) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) return -1;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0 ||
        view->len != n * 8) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "%s must be a contiguous float64 array of %zd values",
                     what, n);
        return -1;
    }
    return 0;
}

/* ---- the Loop type ---------------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    int client;
    int body;
    Py_ssize_t n;       /* actuated joints */
    int *joints;        /* Bullet joint index of each actuated joint */
    int *u_index;       /* its velocity (u) index, as getJointInfo reports it */
    Py_ssize_t n_feet;
    int *feet;          /* Bullet link indices of the feet */
    double dt;
    Servo servo;
    double *theta;      /* scratch: the angles read, the torques applied */
    double *tau;
} Loop;

static void Loop_dealloc(Loop *self) {
    PyMem_Free(self->joints);
    PyMem_Free(self->u_index);
    PyMem_Free(self->feet);
    PyMem_Free(self->theta);
    PyMem_Free(self->tau);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* A sequence of ints into a new array (*out, *len): 0 on success. */
static int int_array(PyObject *seq, int **out, Py_ssize_t *len, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (fast == NULL) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    int *a = PyMem_Malloc((size_t)(n > 0 ? n : 1) * sizeof(int));
    if (a == NULL) {
        Py_DECREF(fast);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        long v = PyLong_AsLong(PySequence_Fast_GET_ITEM(fast, i));
        if (v == -1 && PyErr_Occurred()) {
            PyMem_Free(a);
            Py_DECREF(fast);
            return -1;
        }
        if (v < INT32_MIN || v > INT32_MAX) {
            PyMem_Free(a);
            Py_DECREF(fast);
            PyErr_Format(PyExc_ValueError, "%s: %ld out of range", what, v);
            return -1;
        }
        a[i] = (int)v;
    }
    Py_DECREF(fast);
    *out = a;
    *len = n;
    return 0;
}

static int Loop_init(Loop *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"client", "body", "joints", "u_indices", "feet", "dt_s", "keep",
                             "fresh", "gain", "wmax", "wmin", "slope", "tmax", "kd",
                             "brake_on_torque", NULL};
    PyObject *joints, *u_indices, *feet;
    Servo s;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "iiOOOdddddddddp", kwlist, &self->client,
                                     &self->body, &joints, &u_indices, &feet, &self->dt,
                                     &s.keep, &s.fresh, &s.gain, &s.wmax, &s.wmin, &s.slope,
                                     &s.tmax, &s.kd, &s.brake_on_torque))
        return -1;
    self->servo = s;
    Py_ssize_t n_u;
    PyMem_Free(self->joints);
    PyMem_Free(self->u_index);
    PyMem_Free(self->feet);
    PyMem_Free(self->theta);
    PyMem_Free(self->tau);
    self->joints = self->u_index = self->feet = NULL;
    self->theta = self->tau = NULL;
    if (int_array(joints, &self->joints, &self->n, "joints") != 0) return -1;
    if (int_array(u_indices, &self->u_index, &n_u, "u_indices") != 0) return -1;
    if (int_array(feet, &self->feet, &self->n_feet, "feet") != 0) return -1;
    if (n_u != self->n || self->n == 0) {
        PyErr_SetString(PyExc_ValueError, "joints and u_indices: as many, at least one");
        return -1;
    }
    b3PhysicsClientHandle h = client_handle(self->client);
    if (h == NULL) return -1;
    int n_joints = api.GetNumJoints(h, self->body);
    for (Py_ssize_t i = 0; i < self->n; i++) {
        /* getJointStates and setJointMotorControlArray refuse these: so does the loop. */
        if (self->joints[i] < 0 || self->joints[i] >= n_joints) {
            PyErr_Format(LoopError, "joint index %d out of range (%d joints)", self->joints[i],
                         n_joints);
            return -1;
        }
    }
    self->theta = PyMem_Malloc((size_t)self->n * sizeof(double));
    self->tau = PyMem_Malloc((size_t)self->n * sizeof(double));
    if (self->theta == NULL || self->tau == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* A status of the expected type, or LoopError naming the command. */
static int check_status(b3SharedMemoryStatusHandle st, int expected, const char *what) {
    if (st == NULL) {
        PyErr_Format(LoopError, "%s: no status from the physics server", what);
        return -1;
    }
    int got = api.GetStatusType(st);
    if (got != expected) {
        PyErr_Format(LoopError, "%s: status %d, expected %d", what, got, expected);
        return -1;
    }
    return 0;
}

/* Torques as setJointMotorControlArray(TORQUE_CONTROL, forces=tau) sends them. */
static int apply_torques(b3PhysicsClientHandle h, const Loop *self, const double *tau) {
    b3SharedMemoryCommandHandle cmd =
        api.JointControlCommandInit2(h, self->body, CONTROL_MODE_TORQUE);
    for (Py_ssize_t i = 0; i < self->n; i++)
        api.JointControlSetDesiredForceTorque(cmd, self->u_index[i], tau[i]);
    return check_status(api.SubmitClientCommandAndWaitStatus(h, cmd),
                        CMD_DESIRED_STATE_RECEIVED_COMPLETED, "apply torques");
}

/* One step as stepSimulation takes it (which also checks b3CanSubmitCommand first). */
static int step_once(b3PhysicsClientHandle h) {
    if (!api.CanSubmitCommand(h)) {
        PyErr_SetString(LoopError, "step: the client cannot take a command");
        return -1;
    }
    return check_status(api.SubmitClientCommandAndWaitStatus(h, api.InitStepSimulationCommand(h)),
                        CMD_STEP_FORWARD_SIMULATION_COMPLETED, "step");
}

static PyObject *Loop_run(Loop *self, PyObject *args) {
    Py_ssize_t n_steps;
    PyObject *target_o, *omega_o, *prev_o, *abs_o;
    double c_impulse;
    if (!PyArg_ParseTuple(args, "nOOOOd", &n_steps, &target_o, &omega_o, &prev_o, &abs_o,
                          &c_impulse))
        return NULL;
    if (n_steps < 1) {
        PyErr_SetString(PyExc_ValueError, "n_steps must be at least 1");
        return NULL;
    }
    b3PhysicsClientHandle h = client_handle(self->client);
    if (h == NULL) return NULL;
    Py_buffer vt, vw, vp, va;
    const Py_ssize_t n = self->n;
    if (get_vector(target_o, &vt, n, 0, "q_target") != 0) return NULL;
    if (get_vector(omega_o, &vw, n, 1, "omega") != 0) goto fail_t;
    if (get_vector(prev_o, &vp, n, 1, "prev") != 0) goto fail_w;
    if (get_vector(abs_o, &va, n, 1, "abs_sum") != 0) goto fail_p;
    const double *target = vt.buf;
    double *omega = vw.buf, *prev = vp.buf, *abs_sum = va.buf;
    double *theta = self->theta, *tau = self->tau;
    double self_n = 0.0, ground_n = 0.0;
    const int body = self->body;
    for (Py_ssize_t k = 0; k < n_steps; k++) {
        /* read: getJointStates (one actual-state request, b3GetJointState per joint) */
        b3SharedMemoryStatusHandle st = api.SubmitClientCommandAndWaitStatus(
            h, api.RequestActualStateCommandInit(h, body));
        if (check_status(st, CMD_ACTUAL_STATE_UPDATE_COMPLETED, "read joint states") != 0)
            goto fail;
        for (Py_ssize_t i = 0; i < n; i++) {
            struct b3JointSensorState js;
            if (!api.GetJointState(h, st, self->joints[i], &js)) {
                PyErr_Format(LoopError, "read joint states: joint %d has none", self->joints[i]);
                goto fail;
            }
            theta[i] = js.m_jointPosition;
        }
        servo_step(&self->servo, n, theta, target, omega, prev, abs_sum, tau);
        if (apply_torques(h, self, tau) != 0) goto fail;
        if (step_once(h) != 0) goto fail;
        /* contacts: getContactPoints(bodyA=body), summed as World.contact_normals does */
        b3SharedMemoryCommandHandle cmd = api.InitRequestContactPointInformation(h);
        api.SetContactFilterBodyA(cmd, body);
        if (check_status(api.SubmitClientCommandAndWaitStatus(h, cmd),
                         CMD_CONTACT_POINT_INFORMATION_COMPLETED, "contact points") != 0)
            goto fail;
        struct b3ContactInformation ci = {0, NULL};
        api.GetContactPointInformation(h, &ci);
        if (ci.m_numContactPoints < 0 || (ci.m_numContactPoints > 0 && ci.m_contactPointData == NULL)) {
            PyErr_SetString(LoopError, "contact points: malformed answer");
            goto fail;
        }
        self_n = 0.0;
        ground_n = 0.0;
        for (int c = 0; c < ci.m_numContactPoints; c++) {
            const struct b3ContactPointData *cp = &ci.m_contactPointData[c];
            if (cp->m_bodyUniqueIdB == body) {
                self_n += cp->m_normalForce;
            } else {
                int foot = 0;
                for (Py_ssize_t f = 0; f < self->n_feet; f++)
                    if (cp->m_linkIndexA == self->feet[f]) { foot = 1; break; }
                if (!foot) ground_n += cp->m_normalForce;
            }
        }
        c_impulse += (self_n + ground_n) * self->dt;
    }
    PyBuffer_Release(&va);
    PyBuffer_Release(&vp);
    PyBuffer_Release(&vw);
    PyBuffer_Release(&vt);
    return Py_BuildValue("(ddd)", c_impulse, self_n, ground_n);
fail:
    PyBuffer_Release(&va);
fail_p:
    PyBuffer_Release(&vp);
fail_w:
    PyBuffer_Release(&vw);
fail_t:
    PyBuffer_Release(&vt);
    return NULL;
}

/* replay(torques): apply each row of a C-contiguous (k, n) float64 array and step, as the
 * bare baseline of tests/benchmarks/bench_sim.py does from Python: the engine's own cost
 * through the same C API. */
static PyObject *Loop_replay(Loop *self, PyObject *arg) {
    b3PhysicsClientHandle h = client_handle(self->client);
    if (h == NULL) return NULL;
    Py_buffer v;
    if (PyObject_GetBuffer(arg, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return NULL;
    if (v.itemsize != 8 || v.format == NULL || strcmp(v.format, "d") != 0 ||
        v.len % (self->n * 8) != 0) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_ValueError, "torques must be a contiguous float64 (k, n) array");
        return NULL;
    }
    Py_ssize_t rows = v.len / (self->n * 8);
    const double *tau = v.buf;
    for (Py_ssize_t k = 0; k < rows; k++) {
        if (apply_torques(h, self, tau + k * self->n) != 0 || step_once(h) != 0) {
            PyBuffer_Release(&v);
            return NULL;
        }
    }
    PyBuffer_Release(&v);
    Py_RETURN_NONE;
}

/* servo(theta, target, omega, prev, abs_sum) -> torques as bytes: the C servo model alone
 * (tests hold it to ServoBank.step and servo_step). */
static PyObject *steploop_servo(PyObject *self, PyObject *args, PyObject *kwds) {
    (void)self;
    static char *kwlist[] = {"theta", "target", "omega", "prev", "abs_sum", "keep", "fresh",
                             "gain", "wmax", "wmin", "slope", "tmax", "kd", "brake_on_torque",
                             NULL};
    PyObject *theta_o, *target_o, *omega_o, *prev_o, *abs_o;
    Servo s;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOddddddddp", kwlist, &theta_o, &target_o,
                                     &omega_o, &prev_o, &abs_o, &s.keep, &s.fresh, &s.gain,
                                     &s.wmax, &s.wmin, &s.slope, &s.tmax, &s.kd,
                                     &s.brake_on_torque))
        return NULL;
    Py_buffer vq;
    if (PyObject_GetBuffer(theta_o, &vq, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return NULL;
    Py_ssize_t n = vq.len / 8;
    PyBuffer_Release(&vq);
    Py_buffer vth, vt, vw, vp, va;
    if (get_vector(theta_o, &vth, n, 0, "theta") != 0) return NULL;
    if (get_vector(target_o, &vt, n, 0, "target") != 0) goto f0;
    if (get_vector(omega_o, &vw, n, 1, "omega") != 0) goto f1;
    if (get_vector(prev_o, &vp, n, 1, "prev") != 0) goto f2;
    if (get_vector(abs_o, &va, n, 1, "abs_sum") != 0) goto f3;
    PyObject *out = PyBytes_FromStringAndSize(NULL, n * 8);
    if (out != NULL)
        servo_step(&s, n, vth.buf, vt.buf, vw.buf, vp.buf, va.buf,
                   (double *)PyBytes_AS_STRING(out));
    PyBuffer_Release(&va);
    PyBuffer_Release(&vp);
    PyBuffer_Release(&vw);
    PyBuffer_Release(&vt);
    PyBuffer_Release(&vth);
    return out;
f3:
    PyBuffer_Release(&vp);
f2:
    PyBuffer_Release(&vw);
f1:
    PyBuffer_Release(&vt);
f0:
    PyBuffer_Release(&vth);
    return NULL;
}

static PyMethodDef Loop_methods[] = {
    {"run", (PyCFunction)Loop_run, METH_VARARGS,
     "run(n_steps, q_target, omega, prev, abs_sum, c_impulse) -> (c_impulse, self_n, ground_n)"},
    {"replay", (PyCFunction)Loop_replay, METH_O, "replay(torques): apply and step, row by row"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LoopType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "legbots_core.sim._steploop.Loop",
    .tp_basicsize = sizeof(Loop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The 1 ms step loop of one world's robot (see the module's docstring).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Loop_init,
    .tp_dealloc = (destructor)Loop_dealloc,
    .tp_methods = Loop_methods,
};

static PyMethodDef module_methods[] = {
    {"bind", steploop_bind, METH_VARARGS,
     "bind(path, table_offset, table_bytes, probe, probe_offset): find the b3* API and the "
     "client table in pybullet's loaded extension"},
    {"counts", steploop_counts, METH_VARARGS,
     "counts(client, body) -> (bodies, joints of body) through the C API"},
    {"servo", (PyCFunction)(void (*)(void))steploop_servo, METH_VARARGS | METH_KEYWORDS,
     "servo(theta, target, omega, prev, abs_sum, constants...) -> torques (bytes)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_steploop",
    "The 1 ms step loop in C through Bullet's C client API (docs/sim-speed.md).", -1,
    module_methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__steploop(void) {
    if (PyType_Ready(&LoopType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    LoopError = PyErr_NewException("legbots_core.sim._steploop.LoopError", PyExc_RuntimeError,
                                   NULL);
    if (LoopError == NULL || PyModule_AddObjectRef(m, "LoopError", LoopError) < 0 ||
        PyModule_AddObjectRef(m, "Loop", (PyObject *)&LoopType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
