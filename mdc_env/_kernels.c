/* Compiled kernels of mdc_env.core: the per-step arithmetic of B arms of N modules among M obstacles.
 *
 * Every function here has a numpy reference in mdc_env/core.py, mdc_env/actuators.py,
 * mdc_env/sim/kinematic.py or mdc_env/comms.py (the `_numpy` functions), which it must match to
 * rounding (tests/test_kernels.py; the relay bitwise, tests/test_comms.py). numpy's per-call
 * cost (about 1 us) dominates the arithmetic on arrays of 2 to 72 numbers, which is why this
 * exists: one call here replaces 50 to 100 numpy calls.
 *
 * Calling convention: every array is a C-contiguous buffer (float64 unless noted: bool is one
 * byte, observations are float32); outputs are written in place. Shapes follow from the buffer
 * sizes and are checked against each other. Units are SI (m, rad, s). No -ffast-math: the
 * results must be reproducible and handle inf (padding obstacles, obstacle-free arms).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define MAX_BUFFERS 32

/* The arrays of one call. numpy arrays are read through numpy's C API (a pointer and a few flag
 * checks); anything else through the buffer protocol, whose views are released at the end. numpy
 * answers a buffer request by formatting the dtype string anew every time, which made buffer
 * acquisition cost more than a step's arithmetic on one arm. */
typedef struct {
    Py_buffer views[MAX_BUFFERS];
    int count;
    Py_ssize_t last_items; /* elements of the array taken last */
} Buffers;

/* A call's Buffers, views left uninitialised (zeroing all 32 would write 2.5 kB per call). */
#define NEW_BUFFERS(name) \
    Buffers name;         \
    name.count = 0

static void release(Buffers *b) {
    for (int i = 0; i < b->count; i++) PyBuffer_Release(&b->views[i]);
    b->count = 0;
}

/* The item kind of a buffer: 'd' float64, 'f' float32, '?' one-byte bool, 'q' int64. */
static int kind_matches(const Py_buffer *v, char kind) {
    const char *f = v->format ? v->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (kind == '?') return v->itemsize == 1 && (*f == '?' || *f == 'B' || *f == 'b');
    if (kind == 'q') return v->itemsize == 8 && (*f == 'q' || *f == 'l') && f[1] == '\0';
    return f[0] == kind && f[1] == '\0' && v->itemsize == (kind == 'd' ? 8 : 4);
}

/* The same for a numpy array (native byte order only, as the buffer formats above). */
static int array_kind_matches(PyArrayObject *a, char kind) {
    if (!PyArray_ISNOTSWAPPED(a)) return 0;
    const int t = PyArray_TYPE(a);
    switch (kind) {
        case 'd': return t == NPY_DOUBLE;
        case 'f': return t == NPY_FLOAT;
        case '?': return t == NPY_BOOL || t == NPY_UBYTE || t == NPY_BYTE;
        case 'q': return PyArray_ITEMSIZE(a) == 8 && (t == NPY_LONG || t == NPY_LONGLONG);
        default: return 0;
    }
}

static const char *kind_name(char kind) {
    return kind == 'd' ? "float64" : kind == 'f' ? "float32" : kind == 'q' ? "int64" : "bool";
}

static void *check_items(Py_ssize_t count, Py_ssize_t items, const char *name, void *data) {
    if (items >= 0 && count != items) {
        PyErr_Format(PyExc_ValueError, "%s has %zd elements, expected %zd", name, count, items);
        return NULL;
    }
    return data;
}

/* Take `obj` as a contiguous array of `kind` with `items` elements (items < 0: any count). */
static void *take(Buffers *b, PyObject *obj, char kind, int writable, Py_ssize_t items, const char *name) {
    if (PyArray_Check(obj)) {
        PyArrayObject *a = (PyArrayObject *)obj;
        if (!PyArray_IS_C_CONTIGUOUS(a) || (writable && !PyArray_ISWRITEABLE(a))) {
            PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s array", name, writable ? " writable" : "");
            return NULL;
        }
        if (!array_kind_matches(a, kind)) {
            PyErr_Format(PyExc_TypeError, "%s must hold %s", name, kind_name(kind));
            return NULL;
        }
        b->last_items = PyArray_SIZE(a);
        return check_items(b->last_items, items, name, PyArray_DATA(a));
    }
    if (b->count >= MAX_BUFFERS) {
        PyErr_SetString(PyExc_RuntimeError, "too many buffers");
        return NULL;
    }
    Py_buffer *v = &b->views[b->count];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s array", name, writable ? " writable" : "");
        return NULL;
    }
    b->count++;
    if (!kind_matches(v, kind)) {
        PyErr_Format(PyExc_TypeError, "%s must hold %s", name, kind_name(kind));
        return NULL;
    }
    b->last_items = v->len / v->itemsize;
    return check_items(b->last_items, items, name, v->buf);
}

static Py_ssize_t items_of(Buffers *b) { return b->last_items; }

static int check_nargs(Py_ssize_t nargs, Py_ssize_t expected, const char *name) {
    if (nargs != expected) {
        PyErr_Format(PyExc_TypeError, "%s takes %zd arguments, got %zd", name, expected, nargs);
        return 0;
    }
    return 1;
}

static double clamp01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }

/* ---- geometry --------------------------------------------------------------------------------
 * geometry(angles (B,N,2), lengths (N,), base_rotation (3,3), base_position (3,),
 *          starts (B,M,3), directions (B,M,3), obstacle_radii (B,M), valid (B,M) bool,
 *          rotations_out (B,N,3,3), origins_out (B,N,3), end_effector_out (B,3),
 *          axis_distance_out (B,N,M), s_out (B,N,M), t_out (B,N,M))
 * Frames F_i = F_{i-1} Trans(0,0,l_{i-1}) Ry(theta_y) Rx(theta_x), and for every link axis and
 * obstacle core segment the closest points' parameters (Ericson 5.1.9) and the axis to obstacle
 * surface distance (inf for padding, whose parameters are 0: padding is never the nearest). */
static void frames_one(const double *q, const double *len, const double *base_r, const double *base_p,
                       Py_ssize_t n, double *rot, double *org, double *ee) {
    double parent[9], p[3];
    memcpy(parent, base_r, sizeof parent);
    memcpy(p, base_p, sizeof p);
    for (Py_ssize_t i = 0; i < n; i++) {
        double ca = cos(q[2 * i]), sa = sin(q[2 * i]), cb = cos(q[2 * i + 1]), sb = sin(q[2 * i + 1]);
        const double local[9] = {cb, sb * sa, sb * ca, 0.0, ca, -sa, -sb, cb * sa, cb * ca};
        double *r = rot + 9 * i;
        for (int row = 0; row < 3; row++)
            for (int col = 0; col < 3; col++)
                r[3 * row + col] = parent[3 * row] * local[col] + parent[3 * row + 1] * local[3 + col] +
                                   parent[3 * row + 2] * local[6 + col];
        double *o = org + 3 * i;
        o[0] = p[0], o[1] = p[1], o[2] = p[2];
        p[0] += r[2] * len[i], p[1] += r[5] * len[i], p[2] += r[8] * len[i];
        memcpy(parent, r, sizeof parent);
    }
    ee[0] = p[0], ee[1] = p[1], ee[2] = p[2];
}

static void segment_gaps_one(const double *rot, const double *org, const double *len, Py_ssize_t n,
                             const double *starts, const double *dirs, const double *radii, const char *valid,
                             Py_ssize_t m, double *dist, double *s_out, double *t_out) {
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *r = rot + 9 * i, *p1 = org + 3 * i;
        const double d1[3] = {r[2] * len[i], r[5] * len[i], r[8] * len[i]};
        const double a = len[i] * len[i];
        for (Py_ssize_t j = 0; j < m; j++) {
            const Py_ssize_t k = i * m + j;
            if (!valid[j]) { /* padding: never the nearest, so its closest points are never read */
                s_out[k] = t_out[k] = 0.0;
                dist[k] = INFINITY;
                continue;
            }
            const double *p2 = starts + 3 * j, *d2 = dirs + 3 * j;
            const double w[3] = {p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]};
            const double e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2];
            const double b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2];
            const double c = d1[0] * w[0] + d1[1] * w[1] + d1[2] * w[2];
            const double f = d2[0] * w[0] + d2[1] * w[1] + d2[2] * w[2];
            const double ae = a * e, denom = ae - b * b;
            double s = denom > 1e-9 * ae ? (b * f - c * e) / denom : -c / a;
            s = clamp01(s);
            double t = e > 0.0 ? clamp01((b * s + f) * (1.0 / e)) : 0.0;
            s = clamp01((b * t - c) / a);
            const double g[3] = {w[0] + s * d1[0] - t * d2[0], w[1] + s * d1[1] - t * d2[1],
                                 w[2] + s * d1[2] - t * d2[2]};
            s_out[k] = s;
            t_out[k] = t;
            dist[k] = sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]) - radii[j];
        }
    }
}

/* The buffers of geometry(): inputs from in[0..7], outputs from out[0..5], shapes checked. */
typedef struct {
    const double *q, *len, *base_r, *base_p, *starts, *dirs, *radii;
    const char *valid;
    double *rot, *org, *ee, *dist, *s, *t;
    Py_ssize_t nb, n, m;
} Geometry;

static int take_geometry(Buffers *bufs, PyObject *const *in, PyObject *const *out, Geometry *g) {
    if (!(g->len = take(bufs, in[1], 'd', 0, -1, "lengths"))) return 0;
    const Py_ssize_t n = g->n = items_of(bufs);
    if (!(g->q = take(bufs, in[0], 'd', 0, -1, "angles"))) return 0;
    const Py_ssize_t nb = g->nb = n ? items_of(bufs) / (2 * n) : 0;
    if (nb * 2 * n != items_of(bufs)) {
        PyErr_SetString(PyExc_ValueError, "angles must have shape (B, N, 2)");
        return 0;
    }
    if (!(g->radii = take(bufs, in[6], 'd', 0, -1, "obstacle_radii"))) return 0;
    const Py_ssize_t m = g->m = nb ? items_of(bufs) / nb : 0;
    if (m * nb != items_of(bufs)) {
        PyErr_SetString(PyExc_ValueError, "obstacle_radii must have shape (B, M)");
        return 0;
    }
    return (g->base_r = take(bufs, in[2], 'd', 0, 9, "base_rotation")) &&
           (g->base_p = take(bufs, in[3], 'd', 0, 3, "base_position")) &&
           (g->starts = take(bufs, in[4], 'd', 0, nb * m * 3, "starts")) &&
           (g->dirs = take(bufs, in[5], 'd', 0, nb * m * 3, "directions")) &&
           (g->valid = take(bufs, in[7], '?', 0, nb * m, "valid")) &&
           (g->rot = take(bufs, out[0], 'd', 1, nb * n * 9, "rotations_out")) &&
           (g->org = take(bufs, out[1], 'd', 1, nb * n * 3, "origins_out")) &&
           (g->ee = take(bufs, out[2], 'd', 1, nb * 3, "end_effector_out")) &&
           (g->dist = take(bufs, out[3], 'd', 1, nb * n * m, "axis_distance_out")) &&
           (g->s = take(bufs, out[4], 'd', 1, nb * n * m, "s_out")) &&
           (g->t = take(bufs, out[5], 'd', 1, nb * n * m, "t_out"));
}

static void geometry_arm(const Geometry *g, Py_ssize_t k) {
    const Py_ssize_t n = g->n, m = g->m;
    frames_one(g->q + 2 * n * k, g->len, g->base_r, g->base_p, n, g->rot + 9 * n * k, g->org + 3 * n * k,
               g->ee + 3 * k);
    segment_gaps_one(g->rot + 9 * n * k, g->org + 3 * n * k, g->len, n, g->starts + 3 * m * k, g->dirs + 3 * m * k,
                     g->radii + m * k, g->valid + m * k, m, g->dist + n * m * k, g->s + n * m * k,
                     g->t + n * m * k);
}

static PyObject *k_geometry(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 14, "geometry")) return NULL;
    NEW_BUFFERS(bufs);
    Geometry g = {0};
    const int ok = take_geometry(&bufs, args, args + 8, &g);
    if (ok)
        for (Py_ssize_t k = 0; k < g.nb; k++) geometry_arm(&g, k);
    release(&bufs);
    return ok ? Py_NewRef(Py_None) : NULL;
}

/* ---- sense ----------------------------------------------------------------------------------
 * The proximity sensors of one arm: each link's nearest obstacle (first of equals, as numpy's
 * argmin), whether it is within the sensor range, its surface point in the module's frame, the
 * arm's clearance and end-effector distance, and how many joints sit at their range limit. */
typedef struct {
    const double *len, *link_r, *range, *limit;
    double tolerance;
    Py_ssize_t n, m;
} ArmSense;

static void sense_arm(const ArmSense *a, const double *q, const double *rot, const double *org, const double *ee,
                      const double *goal, const double *dist, const double *sp, const double *tp,
                      const double *starts, const double *dirs, const double *radii, double *distance, char *prox,
                      double *point, double *odist, double *clear, long long *saturated) {
    const Py_ssize_t n = a->n, m = a->m;
    const double dx = goal[0] - ee[0], dy = goal[1] - ee[1], dz = goal[2] - ee[2];
    *distance = sqrt(dx * dx + dy * dy + dz * dz);
    double clearance = INFINITY;
    long long at_limit = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        for (int j = 0; j < 2; j++) at_limit += fabs(q[2 * i + j]) >= a->limit[i] - a->tolerance;
        const double *row = dist + i * m;
        Py_ssize_t best = 0;
        double nearest = m ? row[0] : INFINITY;
        for (Py_ssize_t j = 1; j < m; j++)
            if (row[j] < nearest) nearest = row[j], best = j;
        const double range = a->range[i];
        const int firing = nearest <= range;
        prox[i] = (char)firing;
        odist[i] = nearest < 0.0 ? 0.0 : (nearest > range ? range : nearest);
        const double gap = nearest - a->link_r[i];
        if (gap < clearance) clearance = gap;
        double *out = point + 3 * i;
        out[0] = out[1] = out[2] = 0.0;
        if (!firing) continue;
        const double *r = rot + 9 * i, *o = org + 3 * i;
        const double s = sp[i * m + best], t = tp[i * m + best], ls = a->len[i] * s;
        const double *p2 = starts + 3 * best, *d2 = dirs + 3 * best;
        double core[3], towards[3];
        for (int x = 0; x < 3; x++) {
            core[x] = p2[x] + d2[x] * t;
            towards[x] = o[x] + r[3 * x + 2] * ls - core[x];
        }
        const double norm = sqrt(towards[0] * towards[0] + towards[1] * towards[1] + towards[2] * towards[2]);
        const double scale = radii[best] / (norm > 1e-12 ? norm : 1e-12);
        double rel[3];
        for (int x = 0; x < 3; x++) rel[x] = core[x] + towards[x] * scale - o[x];
        /* R_i^T (surface - o_i) */
        for (int col = 0; col < 3; col++) out[col] = rel[0] * r[col] + rel[1] * r[3 + col] + rel[2] * r[6 + col];
    }
    *clear = clearance;
    *saturated = at_limit;
}

/* Acquires the sensor outputs args[first .. first + 5]: distance (B,), proximity (B,N) bool,
 * obstacle_point (B,N,3), obstacle_distance (B,N), clearance (B,), saturated (B,) int64. */
typedef struct {
    double *distance, *point, *odist, *clear;
    char *prox;
    long long *saturated;
} SenseOut;

static int take_sense_outputs(Buffers *bufs, PyObject *const *args, Py_ssize_t nb, Py_ssize_t n, SenseOut *o) {
    o->distance = take(bufs, args[0], 'd', 1, nb, "distance_out");
    o->prox = o->distance ? take(bufs, args[1], '?', 1, nb * n, "proximity_out") : NULL;
    o->point = o->prox ? take(bufs, args[2], 'd', 1, nb * n * 3, "obstacle_point_out") : NULL;
    o->odist = o->point ? take(bufs, args[3], 'd', 1, nb * n, "obstacle_distance_out") : NULL;
    o->clear = o->odist ? take(bufs, args[4], 'd', 1, nb, "clearance_out") : NULL;
    o->saturated = o->clear ? take(bufs, args[5], 'q', 1, nb, "saturated_out") : NULL;
    return o->saturated != NULL;
}

/* sense(angles (B,N,2), rotations (B,N,3,3), origins (B,N,3), end_effector (B,3), goal (B,3),
 *       axis_distance (B,N,M), s (B,N,M), t (B,N,M), lengths (N,), link_radii (N,), sensor_range (N,),
 *       joint_limit (N,), saturation_tolerance, starts (B,M,3), directions (B,M,3), obstacle_radii (B,M),
 *       distance_out, proximity_out, obstacle_point_out, obstacle_distance_out, clearance_out, saturated_out)
 * The readings of a pose whose geometry is already known. */
static PyObject *k_sense(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 22, "sense")) return NULL;
    ArmSense a;
    a.tolerance = PyFloat_AsDouble(args[12]);
    if (a.tolerance == -1.0 && PyErr_Occurred()) return NULL;
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    if (!(a.len = take(&bufs, args[8], 'd', 0, -1, "lengths"))) goto done;
    a.n = items_of(&bufs);
    const double *ee = take(&bufs, args[3], 'd', 0, -1, "end_effector");
    if (!ee) goto done;
    const Py_ssize_t nb = items_of(&bufs) / 3, n = a.n;
    const double *radii = take(&bufs, args[15], 'd', 0, -1, "obstacle_radii");
    if (!radii) goto done;
    a.m = nb ? items_of(&bufs) / nb : 0;
    const Py_ssize_t m = a.m;
    if (m * nb != items_of(&bufs)) {
        PyErr_SetString(PyExc_ValueError, "obstacle_radii must have shape (B, M)");
        goto done;
    }
    const double *q = take(&bufs, args[0], 'd', 0, nb * n * 2, "angles");
    const double *rot = q ? take(&bufs, args[1], 'd', 0, nb * n * 9, "rotations") : NULL;
    const double *org = rot ? take(&bufs, args[2], 'd', 0, nb * n * 3, "origins") : NULL;
    const double *goal = org ? take(&bufs, args[4], 'd', 0, nb * 3, "goal") : NULL;
    const double *dist = goal ? take(&bufs, args[5], 'd', 0, nb * n * m, "axis_distance") : NULL;
    const double *sp = dist ? take(&bufs, args[6], 'd', 0, nb * n * m, "s") : NULL;
    const double *tp = sp ? take(&bufs, args[7], 'd', 0, nb * n * m, "t") : NULL;
    if (!tp || !(a.link_r = take(&bufs, args[9], 'd', 0, n, "link_radii"))) goto done;
    if (!(a.range = take(&bufs, args[10], 'd', 0, n, "sensor_range"))) goto done;
    if (!(a.limit = take(&bufs, args[11], 'd', 0, n, "joint_limit"))) goto done;
    const double *starts = take(&bufs, args[13], 'd', 0, nb * m * 3, "starts");
    const double *dirs = starts ? take(&bufs, args[14], 'd', 0, nb * m * 3, "directions") : NULL;
    SenseOut o;
    if (!dirs || !take_sense_outputs(&bufs, args + 16, nb, n, &o)) goto done;
    for (Py_ssize_t k = 0; k < nb; k++) {
        const Py_ssize_t nm = n * m;
        sense_arm(&a, q + 2 * n * k, rot + 9 * n * k, org + 3 * n * k, ee + 3 * k, goal + 3 * k, dist + nm * k,
                  sp + nm * k, tp + nm * k, starts + 3 * m * k, dirs + 3 * m * k, radii + m * k, o.distance + k,
                  o.prox + n * k, o.point + 3 * n * k, o.odist + n * k, o.clear + k, o.saturated + k);
    }
    result = Py_NewRef(Py_None);
done:
    release(&bufs);
    return result;
}

/* read(angles (B,N,2), lengths (N,), base_rotation (3,3), base_position (3,), starts (B,M,3),
 *      directions (B,M,3), obstacle_radii (B,M), valid (B,M) bool, goal (B,3), link_radii (N,),
 *      sensor_range (N,), joint_limit (N,), saturation_tolerance,
 *      rotations_out, origins_out, end_effector_out, axis_distance_out, s_out, t_out (as geometry),
 *      distance_out, proximity_out, obstacle_point_out, obstacle_distance_out, clearance_out,
 *      saturated_out (as sense))
 * geometry() and sense() in one call, for a pose whose geometry is not known yet. */
static PyObject *k_read(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 25, "read")) return NULL;
    ArmSense a;
    a.tolerance = PyFloat_AsDouble(args[12]);
    if (a.tolerance == -1.0 && PyErr_Occurred()) return NULL;
    NEW_BUFFERS(bufs);
    Geometry g = {0};
    SenseOut o;
    const double *goal = NULL;
    int ok = take_geometry(&bufs, args, args + 13, &g);
    const Py_ssize_t nb = g.nb, n = g.n, m = g.m;
    ok = ok && (goal = take(&bufs, args[8], 'd', 0, nb * 3, "goal")) &&
         (a.link_r = take(&bufs, args[9], 'd', 0, n, "link_radii")) &&
         (a.range = take(&bufs, args[10], 'd', 0, n, "sensor_range")) &&
         (a.limit = take(&bufs, args[11], 'd', 0, n, "joint_limit")) && take_sense_outputs(&bufs, args + 19, nb, n, &o);
    if (ok) {
        a.len = g.len, a.n = n, a.m = m;
        for (Py_ssize_t k = 0; k < nb; k++) {
            const Py_ssize_t nm = n * m;
            geometry_arm(&g, k);
            sense_arm(&a, g.q + 2 * n * k, g.rot + 9 * n * k, g.org + 3 * n * k, g.ee + 3 * k, goal + 3 * k,
                      g.dist + nm * k, g.s + nm * k, g.t + nm * k, g.starts + 3 * m * k, g.dirs + 3 * m * k,
                      g.radii + m * k, o.distance + k, o.prox + n * k, o.point + 3 * n * k, o.odist + n * k,
                      o.clear + k, o.saturated + k);
        }
    }
    release(&bufs);
    return ok ? Py_NewRef(Py_None) : NULL;
}

/* ---- observations ----------------------------------------------------------------------------
 * observations(rotations (B,N,3,3), origins (B,N,3), end_effector (B,3), goal (B,3), angles (B,N,2),
 *              velocities (B,N,2), proximity (B,N) bool, obstacle_point (B,N,3),
 *              obstacle_distance (B,N), healthy (B,N) bool, constants (N,D) float32, out (B,N,D) float32)
 * Every agent's row as mdc_env.core.OBSERVATION_FIELDS (D = 18); `constants` carries the fields
 * that never change (hops, link length). With a list of N agent names as `out` (one arm), returns
 * a dict of new (D,) float32 arrays instead: the parallel env's observations in one call. */
#define OBS_DIM 18

static double wrap_angle(double a) {
    if (fabs(a) <= M_PI) return a;
    /* numpy.remainder(a + pi, 2 pi) - pi: the remainder takes the divisor's sign. */
    double r = fmod(a + M_PI, 2.0 * M_PI);
    if (r < 0.0) r += 2.0 * M_PI;
    return r - M_PI;
}

/* One agent's row: arm k's module i (flat index `link`), laid out as OBSERVATION_FIELDS. */
typedef struct {
    const float *constants;
    const double *rot, *org, *ee, *goal, *q, *qd, *point, *odist;
    const char *prox, *healthy;
    Py_ssize_t n;
} ObservationInputs;

static void observation_row(const ObservationInputs *in, Py_ssize_t k, Py_ssize_t i, float *row) {
    const Py_ssize_t link = k * in->n + i;
    const double *r = in->rot + 9 * link, *o = in->org + 3 * link;
    memcpy(row, in->constants + OBS_DIM * i, OBS_DIM * sizeof(float));
    const double *targets[2] = {in->ee + 3 * k, in->goal + 3 * k};
    for (int p = 0; p < 2; p++) {
        const double rel[3] = {targets[p][0] - o[0], targets[p][1] - o[1], targets[p][2] - o[2]};
        for (int col = 0; col < 3; col++)
            row[3 * p + col] = (float)(rel[0] * r[col] + rel[1] * r[3 + col] + rel[2] * r[6 + col]);
    }
    row[6] = (float)wrap_angle(in->q[2 * link]);
    row[7] = (float)wrap_angle(in->q[2 * link + 1]);
    row[8] = (float)in->qd[2 * link];
    row[9] = (float)in->qd[2 * link + 1];
    row[10] = in->prox[link] ? 1.0f : 0.0f;
    row[11] = (float)in->point[3 * link];
    row[12] = (float)in->point[3 * link + 1];
    row[13] = (float)in->point[3 * link + 2];
    row[14] = (float)in->odist[link];
    row[15] = in->healthy[link] ? 1.0f : 0.0f;
}

/* observations(..., agents list) for one arm: {agent: new (18,) float32 array}, agent i module i. */
static PyObject *observation_dict(const ObservationInputs *in, Py_ssize_t nb, PyObject *agents) {
    const Py_ssize_t n = in->n;
    if (nb != 1 || PyList_GET_SIZE(agents) != n) {
        PyErr_SetString(PyExc_ValueError, "an agents list takes one arm's readings, one agent per module");
        return NULL;
    }
    PyObject *result = PyDict_New();
    if (!result) return NULL;
    npy_intp dims[1] = {OBS_DIM};
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *row = PyArray_SimpleNew(1, dims, NPY_FLOAT32);
        if (!row) {
            Py_DECREF(result);
            return NULL;
        }
        observation_row(in, 0, i, (float *)PyArray_DATA((PyArrayObject *)row));
        const int failed = PyDict_SetItem(result, PyList_GET_ITEM(agents, i), row);
        Py_DECREF(row);
        if (failed) {
            Py_DECREF(result);
            return NULL;
        }
    }
    return result;
}

static PyObject *k_observations(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 12, "observations")) return NULL;
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    ObservationInputs in;
    in.constants = take(&bufs, args[10], 'f', 0, -1, "constants");
    if (!in.constants) goto done;
    const Py_ssize_t n = in.n = items_of(&bufs) / OBS_DIM;
    if (n * OBS_DIM != items_of(&bufs)) {
        PyErr_SetString(PyExc_ValueError, "constants must have shape (N, 18)");
        goto done;
    }
    in.ee = take(&bufs, args[2], 'd', 0, -1, "end_effector");
    if (!in.ee) goto done;
    const Py_ssize_t nb = items_of(&bufs) / 3;
    if (!((in.rot = take(&bufs, args[0], 'd', 0, nb * n * 9, "rotations")) &&
          (in.org = take(&bufs, args[1], 'd', 0, nb * n * 3, "origins")) &&
          (in.goal = take(&bufs, args[3], 'd', 0, nb * 3, "goal")) &&
          (in.q = take(&bufs, args[4], 'd', 0, nb * n * 2, "angles")) &&
          (in.qd = take(&bufs, args[5], 'd', 0, nb * n * 2, "velocities")) &&
          (in.prox = take(&bufs, args[6], '?', 0, nb * n, "proximity")) &&
          (in.point = take(&bufs, args[7], 'd', 0, nb * n * 3, "obstacle_point")) &&
          (in.odist = take(&bufs, args[8], 'd', 0, nb * n, "obstacle_distance")) &&
          (in.healthy = take(&bufs, args[9], '?', 0, nb * n, "healthy"))))
        goto done;
    if (PyList_Check(args[11])) {
        result = observation_dict(&in, nb, args[11]);
        goto done;
    }
    float *out = take(&bufs, args[11], 'f', 1, nb * n * OBS_DIM, "out");
    if (!out) goto done;
    for (Py_ssize_t k = 0; k < nb; k++)
        for (Py_ssize_t i = 0; i < n; i++) observation_row(&in, k, i, out + OBS_DIM * (k * n + i));
    result = Py_NewRef(Py_None);
done:
    release(&bufs);
    return result;
}

/* ---- limit_velocity --------------------------------------------------------------------------
 * limit_velocity(target (B,N,2), q (B,N,2), qd (B,N,2), joint_limit (N,), max_velocity (N,),
 *                max_acceleration (N,), dt, healthy (B,N) bool or None, out (B,N,2)[, scale (N,)])
 * mdc_env.actuators.limit_velocity for per-module limits: speed, acceleration, then the exact
 * discrete braking distance to either stop (the range limit wins); failed modules get 0.
 * With `scale`, `target` is a normalised command and module i's target is target * scale[i]
 * (the env's step: numpy's broadcast product alone would cost three times this kernel). */
static double braking_speed(double room, double a_max, double dt) {
    const double h = a_max * dt;
    if (room < 0.0) room = 0.0;
    const double m = floor((sqrt(1.0 + 8.0 * room / (dt * h)) - 1.0) / 2.0);
    return (room / dt + h * m * (m + 1.0) / 2.0) / (m + 1.0);
}

static PyObject *k_limit_velocity(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 10 && !check_nargs(nargs, 9, "limit_velocity")) return NULL;
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    const double dt = PyFloat_AsDouble(args[6]);
    if (dt == -1.0 && PyErr_Occurred()) return NULL;
    const double *limit = take(&bufs, args[3], 'd', 0, -1, "joint_limit");
    if (!limit) goto done;
    const Py_ssize_t n = items_of(&bufs);
    const double *target = take(&bufs, args[0], 'd', 0, -1, "target");
    if (!target) goto done;
    const Py_ssize_t nb = n ? items_of(&bufs) / (2 * n) : 0;
    if (nb * 2 * n != items_of(&bufs)) {
        PyErr_SetString(PyExc_ValueError, "target must have shape (B, N, 2)");
        goto done;
    }
    const double *q = take(&bufs, args[1], 'd', 0, nb * n * 2, "q");
    const double *qd = q ? take(&bufs, args[2], 'd', 0, nb * n * 2, "qd") : NULL;
    const double *vmax = qd ? take(&bufs, args[4], 'd', 0, n, "max_velocity") : NULL;
    const double *amax = vmax ? take(&bufs, args[5], 'd', 0, n, "max_acceleration") : NULL;
    if (!amax) goto done;
    const char *healthy = NULL;
    if (args[7] != Py_None && !(healthy = take(&bufs, args[7], '?', 0, nb * n, "healthy"))) goto done;
    double *out = take(&bufs, args[8], 'd', 1, nb * n * 2, "out");
    if (!out) goto done;
    const double *scale = NULL;
    if (nargs == 10 && !(scale = take(&bufs, args[9], 'd', 0, n, "scale"))) goto done;
    for (Py_ssize_t k = 0; k < nb * n; k++) {
        const Py_ssize_t i = k % n;
        const double dv = amax[i] * dt;
        for (int j = 0; j < 2; j++) {
            const Py_ssize_t x = 2 * k + j;
            double v = scale ? target[x] * scale[i] : target[x];
            v = v < -vmax[i] ? -vmax[i] : (v > vmax[i] ? vmax[i] : v);
            v = v < qd[x] - dv ? qd[x] - dv : v;
            v = v > qd[x] + dv ? qd[x] + dv : v;
            /* Twice an upper bound on the distance needed to stop from |v|: with more room than
             * that, the braking speed is at least 2|v| and its bound cannot bind, so it is not
             * computed (the same result; most joints are that far from their stops). */
            const double far = 2.0 * dt * fabs(v) * (fabs(v) / dv + 1.0);
            const double room_up = limit[i] - q[x], room_down = limit[i] + q[x];
            if (!(room_up > far)) {
                const double up = braking_speed(room_up, amax[i], dt);
                v = fmin(v, up > 0.0 ? up : 0.0);
            }
            if (!(room_down > far)) {
                const double down = braking_speed(room_down, amax[i], dt);
                v = fmax(v, -(down > 0.0 ? down : 0.0));
            }
            out[x] = (healthy && !healthy[k]) ? 0.0 : v;
        }
    }
    result = Py_NewRef(Py_None);
done:
    release(&bufs);
    return result;
}

/* ---- reward ----------------------------------------------------------------------------------
 * reward(previous_distance (B,), distance (B,), contacts (B,N) int64, command (B,N,2),
 *        w_progress, w_success, w_collision, w_action, success_tolerance,
 *        terms_out (B,4), reward_out (B,), success_out (B,) bool)
 * mdc_env.core.reward_terms: terms (progress, success, collision, action) and their sum. */
static PyObject *k_reward(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 12, "reward")) return NULL;
    double w[5];
    for (int i = 0; i < 5; i++) {
        w[i] = PyFloat_AsDouble(args[4 + i]);
        if (w[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    const double *distance = take(&bufs, args[1], 'd', 0, -1, "distance");
    if (!distance) goto done;
    const Py_ssize_t nb = items_of(&bufs);
    const long long *contacts = take(&bufs, args[2], 'q', 0, -1, "contacts");
    if (!contacts) goto done;
    const Py_ssize_t n = nb ? items_of(&bufs) / nb : 0;
    if (n * nb != items_of(&bufs)) {
        PyErr_SetString(PyExc_ValueError, "contacts must have shape (B, N)");
        goto done;
    }
    const double *previous = take(&bufs, args[0], 'd', 0, nb, "previous_distance");
    const double *command = previous ? take(&bufs, args[3], 'd', 0, nb * n * 2, "command") : NULL;
    double *terms = command ? take(&bufs, args[9], 'd', 1, nb * 4, "terms_out") : NULL;
    double *reward = terms ? take(&bufs, args[10], 'd', 1, nb, "reward_out") : NULL;
    char *success = reward ? take(&bufs, args[11], '?', 1, nb, "success_out") : NULL;
    if (!success) goto done;
    for (Py_ssize_t k = 0; k < nb; k++) {
        long long touched = 0;
        double squared = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) touched += contacts[k * n + i];
        for (Py_ssize_t x = 0; x < 2 * n; x++) squared += command[2 * n * k + x] * command[2 * n * k + x];
        const int ok = distance[k] <= w[4];
        double *t = terms + 4 * k;
        t[0] = w[0] * (previous[k] - distance[k]);
        t[1] = w[1] * (double)ok;
        t[2] = -w[2] * (double)touched;
        t[3] = -w[3] * (n ? squared / (double)(2 * n) : 0.0);
        reward[k] = t[0] + t[1] + t[2] + t[3];
        success[k] = (char)ok;
    }
    result = Py_NewRef(Py_None);
done:
    release(&bufs);
    return result;
}

/* ---- gather_actions --------------------------------------------------------------------------
 * gather_actions(actions dict, agents list, out (N,2)) -> bool
 * The fast path of parsing a parallel env's action dict: True (and `out` filled, clipped to
 * [-1, 1]) when the dict holds exactly `agents`, each a float32/float64 numpy array of shape (2,) with
 * finite values; False otherwise, and the caller's general parser gives the precise error. */
static PyObject *k_gather_actions(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 3, "gather_actions")) return NULL;
    PyObject *actions = args[0], *agents = args[1];
    if (!PyDict_Check(actions) || !PyList_Check(agents)) Py_RETURN_FALSE;
    const Py_ssize_t n = PyList_GET_SIZE(agents);
    if (PyDict_GET_SIZE(actions) != n) Py_RETURN_FALSE;
    NEW_BUFFERS(bufs);
    double *out = take(&bufs, args[2], 'd', 1, 2 * n, "out");
    if (!out) {
        release(&bufs);
        return NULL;
    }
    int ok = 1;
    for (Py_ssize_t i = 0; i < n && ok; i++) {
        PyObject *value = PyDict_GetItemWithError(actions, PyList_GET_ITEM(agents, i));
        if (value == NULL) {
            if (PyErr_Occurred()) {
                release(&bufs);
                return NULL;
            }
            ok = 0;
            break;
        }
        double x[2] = {0.0, 0.0};
        PyArrayObject *a = (PyArrayObject *)value;
        if (!PyArray_Check(value) || PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) != 2 || !PyArray_ISNOTSWAPPED(a)) {
            ok = 0;
        } else if (PyArray_TYPE(a) == NPY_DOUBLE) {
            x[0] = *(const double *)PyArray_GETPTR1(a, 0), x[1] = *(const double *)PyArray_GETPTR1(a, 1);
        } else if (PyArray_TYPE(a) == NPY_FLOAT) {
            x[0] = *(const float *)PyArray_GETPTR1(a, 0), x[1] = *(const float *)PyArray_GETPTR1(a, 1);
        } else {
            ok = 0;
        }
        for (int j = 0; j < 2 && ok; j++) {
            if (!isfinite(x[j])) ok = 0;
            out[2 * i + j] = x[j] < -1.0 ? -1.0 : (x[j] > 1.0 ? 1.0 : x[j]);
        }
    }
    release(&bufs);
    return PyBool_FromLong(ok);
}

/* ---- all_within -----------------------------------------------------------------------------
 * all_within(values, bounds) -> bool, both sequences of floats of one length
 * Whether |values[i]| <= bounds[i] for every i (False for a NaN): the physics backend's per-substep
 * torque check, where the Python expression costs as much as a fifth of a physics substep. */
static PyObject *k_all_within(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 2, "all_within")) return NULL;
    PyObject *values = PySequence_Fast(args[0], "values must be a sequence of floats");
    if (!values) return NULL;
    PyObject *bounds = PySequence_Fast(args[1], "bounds must be a sequence of floats");
    if (!bounds) {
        Py_DECREF(values);
        return NULL;
    }
    PyObject *result = NULL;
    const Py_ssize_t n = PySequence_Fast_GET_SIZE(values);
    if (PySequence_Fast_GET_SIZE(bounds) != n) {
        PyErr_SetString(PyExc_ValueError, "values and bounds must have the same length");
        goto done;
    }
    PyObject **v = PySequence_Fast_ITEMS(values), **b = PySequence_Fast_ITEMS(bounds);
    int ok = 1;
    for (Py_ssize_t i = 0; i < n && ok; i++) {
        const double x = PyFloat_AsDouble(v[i]), limit = PyFloat_AsDouble(b[i]);
        if ((x == -1.0 || limit == -1.0) && PyErr_Occurred()) goto done;
        ok = fabs(x) <= limit; /* false for NaN */
    }
    result = PyBool_FromLong(ok);
done:
    Py_DECREF(values);
    Py_DECREF(bounds);
    return result;
}

/* ---- contact sweep ---------------------------------------------------------------------------
 * contact_sweep(rows (R,) int64, angles (B,N,2), velocities (B,N,2), locked (B,N) bool,
 *               start pose and end pose: rotations (B,N,3,3), origins (B,N,3), end_effector (B,3),
 *               axis_distance (B,N,M), axis_parameter (B,N,M), core_parameter (B,N,M) each,
 *               lengths (N,), base_rotation (3,3), base_position (3,), link_radii (N,), joint_limit (N,),
 *               max_velocity (N,), torque_cost (2N,), settings (11,), starts (B,M,3), directions (B,M,3),
 *               obstacle_radii (B,M), valid (B,M) bool, angles_out (R,N,2), velocities_out (R,N,2),
 *               touched_out (R,N,M) bool, constrained_out (R,) bool, waypoints_out (R,W,N,2) or None,
 *               counts_out (R,) int64 or None)
 * mdc_env.sim.kinematic.sweep_arm for the arms `rows` of a batch: the control step cut into sub-steps in
 * which each link travels at most half its clearance (or the sub-step travel near obstacles), whose
 * velocity gives way to the contacts (the torque-weighted least change, a small linear programme solved
 * by a bounded primal simplex). The start and end poses are the batch's geometry now and at the
 * commanded end of the step. settings: control_dt, contact margin, hold gap, sub-step travel, speed
 * growth, path slack, most sub-steps, retries, infeasibility price, simplex pivots, simplex tolerance.
 * Every step mirrors the reference, the same geometry code included, so the two agree to rounding. */
typedef struct {
    Py_ssize_t n, m, j;                   /* modules, obstacles, joints (2n) */
    const double *len, *base_r, *base_p, *link_r, *limit, *vmax, *cost;
    const double *starts, *dirs, *radii; /* this arm's obstacles */
    const char *valid;
    double dt, margin, hold, travel, growth, slack, infeasible, tolerance;
    int max_substeps, max_retries, pivots;
} SweepArm;

/* Frames and surface gaps (link surface to obstacle surface) of one pose. */
typedef struct {
    double *rot, *org, ee[3], *dist, *s, *t, *gap;
} SweepPose;

/* Work arrays of one call, sized for its arm (one allocation). */
typedef struct {
    SweepPose pose, next;
    double *q, *q_new, *v_sub, *pace, *command, *low, *high, *speed, *allow, *chord, *spin, *total, *offset;
    double *rates, *g, *threshold, *required; /* candidate pairs: (P, J), (P,) ... */
    Py_ssize_t *pair;                          /* candidate pair index i * m + k */
    char *active, *forced, *deviated, *inside, *within;
    /* give-way programme */
    double *rows, *shortfall, *base, *below, *above, *change;
    double *columns, *upper, *prices, *values, *matrix, *lu, *duals, *w, *rhs;
    Py_ssize_t *basis, *order, *perm;
    char *at_upper;
    double *memory;
} SweepWork;

static void sweep_pose(const SweepArm *a, const double *q, SweepPose *p) {
    frames_one(q, a->len, a->base_r, a->base_p, a->n, p->rot, p->org, p->ee);
    segment_gaps_one(p->rot, p->org, a->len, a->n, a->starts, a->dirs, a->radii, a->valid, a->m, p->dist, p->s,
                     p->t);
    for (Py_ssize_t i = 0; i < a->n; i++)
        for (Py_ssize_t k = 0; k < a->m; k++) p->gap[i * a->m + k] = p->dist[i * a->m + k] - a->link_r[i];
}

/* mdc_env.sim.kinematic._link_speeds: each link's faster end's speed (m/s) at joint velocities u into w->speed. */
static void sweep_link_speeds(const SweepArm *a, SweepWork *w, const SweepPose *p, const double *u) {
    const Py_ssize_t n = a->n;
    for (Py_ssize_t j = 0; j < n; j++) {
        const double *r = p->rot + 9 * j, *parent = j ? p->rot + 9 * (j - 1) : a->base_r, *o = p->org + 3 * j;
        double *spin = w->spin + 3 * j, *total = w->total + 3 * j, *offset = w->offset + 3 * j;
        for (int c = 0; c < 3; c++) spin[c] = u[2 * j] * r[3 * c] + u[2 * j + 1] * parent[3 * c + 1];
        const double cross[3] = {spin[1] * o[2] - spin[2] * o[1], spin[2] * o[0] - spin[0] * o[2],
                                 spin[0] * o[1] - spin[1] * o[0]};
        for (int c = 0; c < 3; c++) {
            total[c] = j ? w->total[3 * (j - 1) + c] + spin[c] : spin[c];
            offset[c] = j ? w->offset[3 * (j - 1) + c] + cross[c] : cross[c];
        }
    }
    double previous = 0.0;
    for (Py_ssize_t e = 0; e <= n; e++) {
        const double *end = e < n ? p->org + 3 * e : p->ee;
        const Py_ssize_t i = e < n ? e : n - 1;
        const double *tw = w->total + 3 * i, *of = w->offset + 3 * i;
        const double vel[3] = {tw[1] * end[2] - tw[2] * end[1] - of[0], tw[2] * end[0] - tw[0] * end[2] - of[1],
                               tw[0] * end[1] - tw[1] * end[0] - of[2]};
        const double speed = sqrt(vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2]);
        if (e) w->speed[e - 1] = previous > speed ? previous : speed;
        previous = speed;
    }
}

/* mdc_env.sim.kinematic._chords between two poses into chord (n,). */
static void sweep_chords(const SweepArm *a, const SweepPose *x, const SweepPose *y, double *chord) {
    double previous = 0.0;
    for (Py_ssize_t e = 0; e <= a->n; e++) {
        const double *p = e < a->n ? x->org + 3 * e : x->ee, *q = e < a->n ? y->org + 3 * e : y->ee;
        const double d[3] = {q[0] - p[0], q[1] - p[1], q[2] - p[2]};
        const double moved = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        if (e) chord[e - 1] = previous > moved ? previous : moved;
        previous = moved;
    }
}

/* mdc_env.sim.kinematic._path_clear for pair x (link x / m), given the chords. */
static int sweep_pair_clear(const SweepArm *a, const SweepPose *x, const SweepPose *y, const double *chord,
                            Py_ssize_t k) {
    const double low = x->gap[k] < y->gap[k] ? x->gap[k] : y->gap[k];
    return low - a->margin > a->slack * chord[k / a->m];
}

/* mdc_env.sim.kinematic.gap_rates of pair (link i, obstacle k) into row (J,). */
static void sweep_gap_rates(const SweepArm *a, const SweepPose *p, Py_ssize_t i, Py_ssize_t k, double *row) {
    const Py_ssize_t n = a->n, x = i * a->m + k;
    const double *r = p->rot + 9 * i, *o = p->org + 3 * i, *st = a->starts + 3 * k, *d = a->dirs + 3 * k;
    const double along = a->len[i] * p->s[x], t = p->t[x];
    const double point[3] = {o[0] + r[2] * along, o[1] + r[5] * along, o[2] + r[8] * along};
    double normal[3] = {point[0] - (st[0] + d[0] * t), point[1] - (st[1] + d[1] * t),
                        point[2] - (st[2] + d[2] * t)};
    double norm = sqrt(normal[0] * normal[0] + normal[1] * normal[1] + normal[2] * normal[2]);
    norm = norm > 1e-12 ? norm : 1e-12;
    for (int c = 0; c < 3; c++) normal[c] /= norm;
    for (Py_ssize_t jm = 0; jm < n; jm++) {
        if (jm > i) {
            row[2 * jm] = row[2 * jm + 1] = 0.0;
            continue;
        }
        const double *rj = p->rot + 9 * jm, *oj = p->org + 3 * jm;
        const double *parent = jm ? p->rot + 9 * (jm - 1) : a->base_r;
        const double xa[3] = {rj[0], rj[3], rj[6]}, ya[3] = {parent[1], parent[4], parent[7]};
        const double l[3] = {point[0] - oj[0], point[1] - oj[1], point[2] - oj[2]};
        const double cx[3] = {xa[1] * l[2] - xa[2] * l[1], xa[2] * l[0] - xa[0] * l[2], xa[0] * l[1] - xa[1] * l[0]};
        const double cy[3] = {ya[1] * l[2] - ya[2] * l[1], ya[2] * l[0] - ya[0] * l[2], ya[0] * l[1] - ya[1] * l[0]};
        row[2 * jm] = normal[0] * cx[0] + normal[1] * cx[1] + normal[2] * cx[2];
        row[2 * jm + 1] = normal[0] * cy[0] + normal[1] * cy[1] + normal[2] * cy[2];
    }
}

/* Solve matrix x = rhs (k x k, row-major; transposed if `transpose`) by Gaussian elimination with
 * partial pivoting; `lu` and `perm` are work space. Returns 0 if singular. */
static int sweep_solve(Py_ssize_t k, const double *matrix, int transpose, const double *rhs, double *x, double *lu,
                       Py_ssize_t *perm) {
    for (Py_ssize_t r = 0; r < k; r++)
        for (Py_ssize_t c = 0; c < k; c++) lu[r * k + c] = transpose ? matrix[c * k + r] : matrix[r * k + c];
    for (Py_ssize_t r = 0; r < k; r++) x[r] = rhs[r], perm[r] = r;
    for (Py_ssize_t c = 0; c < k; c++) {
        Py_ssize_t best = c;
        for (Py_ssize_t r = c + 1; r < k; r++)
            if (fabs(lu[r * k + c]) > fabs(lu[best * k + c])) best = r;
        if (lu[best * k + c] == 0.0) return 0;
        if (best != c) {
            for (Py_ssize_t q = 0; q < k; q++) {
                const double tmp = lu[c * k + q];
                lu[c * k + q] = lu[best * k + q], lu[best * k + q] = tmp;
            }
            const double tmp = x[c];
            x[c] = x[best], x[best] = tmp;
        }
        for (Py_ssize_t r = c + 1; r < k; r++) {
            const double f = lu[r * k + c] / lu[c * k + c];
            if (f == 0.0) continue;
            for (Py_ssize_t q = c; q < k; q++) lu[r * k + q] -= f * lu[c * k + q];
            x[r] -= f * x[c];
        }
    }
    for (Py_ssize_t r = k - 1; r >= 0; r--) {
        double sum = x[r];
        for (Py_ssize_t q = r + 1; q < k; q++) sum -= lu[r * k + q] * x[q];
        x[r] = sum / lu[r * k + r];
    }
    return 1;
}

/* mdc_env.sim.kinematic._least_change: delta (J,) minimising sum cost |delta| with rows delta >= shortfall
 * (K rows) and below <= delta <= above, by the same bounded primal simplex. */
static void sweep_least_change(const SweepArm *a, SweepWork *w, Py_ssize_t kr, double *delta) {
    const Py_ssize_t jn = a->j, nv = 2 * jn + 2 * kr;
    double *col = w->columns, *upper = w->upper, *prices = w->prices, *values = w->values;
    for (Py_ssize_t r = 0; r < kr; r++) {
        const double sign = w->shortfall[r] >= 0.0 ? 1.0 : -1.0;
        double *c = col + r * nv;
        for (Py_ssize_t q = 0; q < jn; q++) c[q] = w->rows[r * jn + q] * sign, c[jn + q] = -w->rows[r * jn + q] * sign;
        for (Py_ssize_t q = 0; q < kr; q++) c[2 * jn + q] = (q == r) ? -sign : 0.0, c[2 * jn + kr + q] = q == r;
        upper[2 * jn + kr + r] = sign > 0.0 ? INFINITY : 0.0;
        w->basis[r] = (sign > 0.0 ? 2 * jn + kr : 2 * jn) + r;
    }
    for (Py_ssize_t q = 0; q < jn; q++) {
        upper[q] = w->above[q], upper[jn + q] = -w->below[q];
        prices[q] = prices[jn + q] = a->cost[q];
    }
    for (Py_ssize_t q = 0; q < kr; q++) {
        upper[2 * jn + q] = INFINITY;
        prices[2 * jn + q] = 0.0, prices[2 * jn + kr + q] = a->infeasible;
    }
    for (Py_ssize_t q = 0; q < nv; q++) values[q] = 0.0, w->at_upper[q] = 0;
    for (Py_ssize_t r = 0; r < kr; r++) values[w->basis[r]] = fabs(w->shortfall[r]);
    for (int pivot = 0; pivot < a->pivots; pivot++) {
        for (Py_ssize_t r = 0; r < kr; r++) {
            for (Py_ssize_t c = 0; c < kr; c++) w->matrix[r * kr + c] = col[r * nv + w->basis[c]];
            w->rhs[r] = prices[w->basis[r]];
        }
        if (!sweep_solve(kr, w->matrix, 1, w->rhs, w->duals, w->lu, w->perm)) break;
        Py_ssize_t entering = -1;
        double direction = 0.0;
        for (Py_ssize_t q = 0; q < nv && entering < 0; q++) {
            int basic = 0;
            for (Py_ssize_t r = 0; r < kr; r++) basic |= w->basis[r] == q;
            if (basic) continue;
            double reduced = prices[q];
            for (Py_ssize_t r = 0; r < kr; r++) reduced -= w->duals[r] * col[r * nv + q];
            const double tol = a->tolerance * (1.0 + fabs(prices[q]));
            if (!w->at_upper[q] && reduced < -tol && upper[q] > 0.0) entering = q, direction = 1.0;
            else if (w->at_upper[q] && reduced > tol) entering = q, direction = -1.0;
        }
        if (entering < 0) break;
        for (Py_ssize_t r = 0; r < kr; r++) w->rhs[r] = col[r * nv + entering];
        if (!sweep_solve(kr, w->matrix, 0, w->rhs, w->w, w->lu, w->perm)) break;
        for (Py_ssize_t r = 0; r < kr; r++) w->w[r] *= direction;
        /* Rows in the order of their basic variable (Bland: among equal ratios the lowest leaves). */
        for (Py_ssize_t r = 0; r < kr; r++) w->order[r] = r;
        for (Py_ssize_t r = 1; r < kr; r++)
            for (Py_ssize_t q = r; q > 0 && w->basis[w->order[q - 1]] > w->basis[w->order[q]]; q--) {
                const Py_ssize_t tmp = w->order[q];
                w->order[q] = w->order[q - 1], w->order[q - 1] = tmp;
            }
        double step = upper[entering];
        Py_ssize_t leaving = -1;
        int to_upper = 0;
        for (Py_ssize_t o = 0; o < kr; o++) {
            const Py_ssize_t r = w->order[o], var = w->basis[r];
            double ratio;
            int hits_upper;
            if (w->w[r] > a->tolerance) ratio = values[var] / w->w[r], hits_upper = 0;
            else if (w->w[r] < -a->tolerance && isfinite(upper[var]))
                ratio = (upper[var] - values[var]) / -w->w[r], hits_upper = 1;
            else continue;
            if (ratio < step) step = ratio > 0.0 ? ratio : 0.0, leaving = r, to_upper = hits_upper;
        }
        for (Py_ssize_t r = 0; r < kr; r++) values[w->basis[r]] -= step * w->w[r];
        values[entering] += direction * step;
        if (leaving < 0) {
            w->at_upper[entering] = direction > 0.0;
            values[entering] = direction > 0.0 ? upper[entering] : 0.0;
            continue;
        }
        const Py_ssize_t var = w->basis[leaving];
        values[var] = to_upper ? upper[var] : 0.0;
        w->at_upper[var] = (char)to_upper;
        w->at_upper[entering] = 0;
        w->basis[leaving] = entering;
    }
    for (Py_ssize_t q = 0; q < jn; q++) delta[q] = values[q] - values[jn + q];
}

/* mdc_env.sim.kinematic.give_way over the active candidate pairs into w->v_sub. */
static void sweep_give_way(const SweepArm *a, SweepWork *w, const double *v, Py_ssize_t count) {
    const Py_ssize_t jn = a->j;
    Py_ssize_t kr = 0;
    for (Py_ssize_t p = 0; p < count; p++) {
        if (!w->active[p]) continue;
        memcpy(w->rows + kr * jn, w->rates + p * jn, jn * sizeof(double));
        w->shortfall[kr] = w->required[p];
        kr++;
    }
    for (Py_ssize_t q = 0; q < jn; q++) {
        const double b = v[q] < w->low[q] ? w->low[q] : (v[q] > w->high[q] ? w->high[q] : v[q]);
        w->base[q] = b, w->below[q] = w->low[q] - b, w->above[q] = w->high[q] - b;
    }
    for (Py_ssize_t r = 0; r < kr; r++) {
        double dot = 0.0;
        for (Py_ssize_t q = 0; q < jn; q++) dot += w->rows[r * jn + q] * w->base[q];
        w->shortfall[r] -= dot;
    }
    sweep_least_change(a, w, kr, w->change);
    for (Py_ssize_t q = 0; q < jn; q++) w->v_sub[q] = w->change[q] != 0.0 ? w->base[q] + w->change[q] : v[q];
}

/* mdc_env.sim.kinematic._contact_velocity into w->v_sub and w->active (over the candidate pairs:
 * within reach, or forced); returns their number, and in *gave_way whether any was constrained. */
static Py_ssize_t sweep_contact_velocity(const SweepArm *a, SweepWork *w, const double *v, double tau,
                                         int *gave_way) {
    const Py_ssize_t jn = a->j, nm = a->n * a->m;
    Py_ssize_t count = 0;
    *gave_way = 0;
    for (Py_ssize_t x = 0; x < nm; x++) {
        if (!(w->within[x] || w->forced[x])) continue;
        w->pair[count] = x;
        const double g = w->g[count] = w->pose.gap[x];
        sweep_gap_rates(a, &w->pose, x / a->m, x % a->m, w->rates + count * jn);
        w->threshold[count] = g > a->margin ? 0.0 : (g < a->hold ? g : a->hold);
        w->required[count] = (a->hold - g) / tau;
        double rate = 0.0;
        for (Py_ssize_t q = 0; q < jn; q++) rate += w->rates[count * jn + q] * v[q];
        w->active[count] = w->forced[x] || g + tau * rate < w->threshold[count];
        count++;
    }
    memcpy(w->v_sub, v, jn * sizeof(double));
    int any = 0;
    for (Py_ssize_t p = 0; p < count; p++) any |= w->active[p];
    if (!any) return count;
    *gave_way = 1;
    for (;;) {
        sweep_give_way(a, w, v, count);
        int more = 0;
        for (Py_ssize_t p = 0; p < count; p++) {
            if (w->active[p]) continue;
            double rate = 0.0;
            for (Py_ssize_t q = 0; q < jn; q++) rate += w->rates[p * jn + q] * w->v_sub[q];
            if (w->g[p] + tau * rate < w->threshold[p]) w->active[p] = 1, more = 1;
        }
        if (!more) break;
    }
    return count;
}

/* mdc_env.sim.kinematic._joint_bounds into w->low, w->high. */
static void sweep_bounds(const SweepArm *a, SweepWork *w, const double *q, const char *locked, double tau) {
    for (Py_ssize_t x = 0; x < a->j; x++) {
        const double vmax = a->vmax[x / 2], limit = a->limit[x / 2];
        double low = (-limit - q[x]) / tau, high = (limit - q[x]) / tau;
        low = -vmax > low ? -vmax : low;
        high = vmax < high ? vmax : high;
        high = high > low ? high : low;
        w->low[x] = locked[x / 2] ? 0.0 : low;
        w->high[x] = locked[x / 2] ? 0.0 : high;
    }
}

/* mdc_env.sim.kinematic._substep: fills w->q_new, w->next, w->v_sub; returns the fraction taken and in
 * *gave_way whether the velocity gave way to a contact (else it is the commanded one). */
static double sweep_substep(const SweepArm *a, SweepWork *w, const double *v, const char *locked, double h,
                            int *gave_way) {
    const Py_ssize_t jn = a->j, nm = a->n * a->m;
    sweep_link_speeds(a, w, &w->pose, v);
    for (Py_ssize_t x = 0; x < nm; x++) {
        const double travel = (a->growth * h * a->dt) * w->speed[x / a->m];
        w->within[x] = w->pose.gap[x] - a->margin <= travel;
    }
    memset(w->forced, 0, (size_t)nm);
    for (int attempt = 0; attempt < a->max_retries; attempt++) {
        const int last = attempt == a->max_retries - 1;
        const double tau = h * a->dt;
        sweep_bounds(a, w, w->q, locked, tau);
        for (Py_ssize_t q = 0; q < jn; q++) { /* joints pushed off their way: their command, within range */
            const double c = v[q] < w->low[q] ? w->low[q] : (v[q] > w->high[q] ? w->high[q] : v[q]);
            w->command[q] = w->deviated[q] ? c : v[q];
        }
        const Py_ssize_t count = sweep_contact_velocity(a, w, w->command, tau, gave_way);
        if (*gave_way) {
            sweep_link_speeds(a, w, &w->pose, w->v_sub);
            double excess = 0.0;
            for (Py_ssize_t i = 0; i < a->n; i++) excess = fmax(excess, a->growth * tau * w->speed[i] / w->allow[i]);
            if (excess > 1.0 + 1e-9 && !last) { /* back-driven joints would carry a link farther than it may go */
                h /= excess;
                continue;
            }
        }
        for (Py_ssize_t q = 0; q < jn; q++) w->q_new[q] = w->q[q] + w->v_sub[q] * tau;
        sweep_pose(a, w->q_new, &w->next);
        if (last) break;
        sweep_chords(a, &w->pose, &w->next, w->chord);
        int overshot = 0;
        for (Py_ssize_t i = 0; i < a->n; i++) overshot |= w->chord[i] > 2.0 * w->allow[i];
        if (overshot) {
            h *= 0.5;
            continue;
        }
        int unsafe = 0;
        for (Py_ssize_t x = 0; x < nm; x++)
            if (!w->within[x] && !sweep_pair_clear(a, &w->pose, &w->next, w->chord, x)) w->within[x] = 1, unsafe = 1;
        if (unsafe) continue;
        int inside = 0, unconstrained = 0;
        for (Py_ssize_t x = 0; x < nm; x++) {
            const double floor_gap = w->pose.gap[x] < 0.0 ? w->pose.gap[x] : 0.0;
            w->inside[x] = w->next.gap[x] < floor_gap;
            inside |= w->inside[x];
        }
        if (!inside) break;
        for (Py_ssize_t x = 0; x < nm; x++) {
            if (!w->inside[x]) continue;
            int was_active = 0;
            for (Py_ssize_t p = 0; p < count; p++) was_active |= w->pair[p] == x && w->active[p];
            unconstrained |= !was_active;
        }
        if (unconstrained)
            for (Py_ssize_t x = 0; x < nm; x++) w->forced[x] |= w->inside[x];
        else
            h *= 0.5;
    }
    return h;
}

/* A pose from the batch arrays (arm k) into p, with its surface gaps. */
static void sweep_take_pose(const SweepArm *a, const double *const *pose, Py_ssize_t k, SweepPose *p) {
    const Py_ssize_t n = a->n, nm = n * a->m;
    memcpy(p->rot, pose[0] + 9 * n * k, 9 * n * sizeof(double));
    memcpy(p->org, pose[1] + 3 * n * k, 3 * n * sizeof(double));
    memcpy(p->ee, pose[2] + 3 * k, 3 * sizeof(double));
    memcpy(p->dist, pose[3] + nm * k, nm * sizeof(double));
    memcpy(p->s, pose[4] + nm * k, nm * sizeof(double));
    memcpy(p->t, pose[5] + nm * k, nm * sizeof(double));
    for (Py_ssize_t x = 0; x < nm; x++) p->gap[x] = p->dist[x] - a->link_r[x / a->m];
}

/* mdc_env.sim.kinematic.sweep_arm for one arm. */
static void sweep_one(const SweepArm *a, SweepWork *w, const double *q0, const double *v, const char *locked,
                      double *angles, double *velocities, char *touched, char *constrained, double *waypoints,
                      Py_ssize_t capacity, long long *recorded) {
    const Py_ssize_t n = a->n, jn = a->j, nm = n * a->m;
    memset(touched, 0, (size_t)nm);
    memset(w->deviated, 0, (size_t)jn);
    Py_ssize_t points = 0;
    if (waypoints && points < capacity) memcpy(waypoints + jn * points++, q0, jn * sizeof(double));
    sweep_chords(a, &w->pose, &w->next, w->chord); /* w->pose, w->next: the step's start and commanded end */
    int clear = 1;
    for (Py_ssize_t x = 0; x < nm && clear; x++) clear = sweep_pair_clear(a, &w->pose, &w->next, w->chord, x);
    if (clear) { /* no link comes within the margin on the way: the commanded motion, as it is */
        for (Py_ssize_t q = 0; q < jn; q++) angles[q] = q0[q] + v[q] * a->dt, velocities[q] = v[q];
        if (waypoints && points < capacity) memcpy(waypoints + jn * points++, angles, jn * sizeof(double));
        *constrained = 0;
        if (recorded) *recorded = points;
        return;
    }
    memcpy(w->q, q0, jn * sizeof(double));
    const double *pace = v; /* the velocity the next sub-step's length is predicted from */
    double done = 0.0;
    for (int count = 0; count < a->max_substeps; count++) {
        const double remaining = 1.0 - done;
        if (remaining <= 1e-12) break;
        sweep_link_speeds(a, w, &w->pose, pace);
        double h = remaining;
        for (Py_ssize_t i = 0; i < n; i++) { /* what each link may travel now, and for how long */
            double nearest = INFINITY;
            for (Py_ssize_t k = 0; k < a->m; k++) nearest = fmin(nearest, w->pose.gap[i * a->m + k]);
            const double half = 0.5 * (nearest - a->margin);
            w->allow[i] = half > a->travel ? half : a->travel;
            const double most = w->allow[i] / ((a->growth * a->dt) * w->speed[i]); /* inf for a link at rest */
            h = most < h ? most : h;
        }
        if (count == a->max_substeps - 1) h = remaining;
        int gave_way;
        h = sweep_substep(a, w, v, locked, h, &gave_way);
        const double *v_sub = w->v_sub;
        for (Py_ssize_t x = 0; x < nm; x++) touched[x] |= w->next.gap[x] <= a->margin;
        for (Py_ssize_t q = 0; q < jn; q++) w->deviated[q] |= v_sub[q] != v[q];
        const SweepPose swap = w->pose;
        w->pose = w->next, w->next = swap;
        double *tmp = w->q;
        w->q = w->q_new, w->q_new = tmp;
        memcpy(w->pace, v_sub, jn * sizeof(double)); /* the next sub-step is sized on this one's velocity */
        pace = w->pace;
        done += h;
        if (waypoints && points < capacity) memcpy(waypoints + jn * points++, w->q, jn * sizeof(double));
    }
    int any = 0;
    for (Py_ssize_t q = 0; q < jn; q++) any |= w->deviated[q];
    for (Py_ssize_t q = 0; q < jn; q++) {
        const int moved = any && w->deviated[q];
        angles[q] = moved ? w->q[q] : q0[q] + v[q] * a->dt;
        velocities[q] = moved ? (angles[q] - q0[q]) / a->dt : v[q];
    }
    *constrained = (char)any;
    if (recorded) *recorded = points;
}

/* Carve the work arrays of one arm of n modules among m obstacles out of one allocation. */
static int sweep_work(SweepWork *w, Py_ssize_t n, Py_ssize_t m) {
    const Py_ssize_t jn = 2 * n, nm = n * m, nv = 2 * jn + 2 * nm;
    const Py_ssize_t doubles = 2 * (12 * n + 4 * nm) + 7 * jn + 12 * n + 2 * nm * jn + 4 * nm + 4 * jn + nm * nv +
                               3 * nv + 2 * nm * nm + 3 * nm + 1;
    const Py_ssize_t indices = 4 * nm + 1, chars = 4 * nm + jn + nv + 1;
    char *block = malloc(doubles * sizeof(double) + indices * sizeof(Py_ssize_t) + chars);
    if (!block) {
        PyErr_NoMemory();
        return 0;
    }
    w->memory = (double *)block;
    double *d = w->memory;
#define CARVE(field, count) (field = d, d += (count))
    SweepPose *poses[2] = {&w->pose, &w->next};
    for (int p = 0; p < 2; p++) {
        CARVE(poses[p]->rot, 9 * n);
        CARVE(poses[p]->org, 3 * n);
        CARVE(poses[p]->dist, nm);
        CARVE(poses[p]->s, nm);
        CARVE(poses[p]->t, nm);
        CARVE(poses[p]->gap, nm);
    }
    CARVE(w->q, jn), CARVE(w->q_new, jn), CARVE(w->v_sub, jn), CARVE(w->pace, jn), CARVE(w->command, jn);
    CARVE(w->low, jn);
    CARVE(w->high, jn), CARVE(w->speed, n), CARVE(w->allow, n), CARVE(w->chord, n), CARVE(w->spin, 3 * n);
    CARVE(w->total, 3 * n);
    CARVE(w->offset, 3 * n);
    CARVE(w->rates, nm * jn), CARVE(w->g, nm), CARVE(w->threshold, nm), CARVE(w->required, nm);
    CARVE(w->rows, nm * jn), CARVE(w->shortfall, nm);
    CARVE(w->base, jn), CARVE(w->below, jn), CARVE(w->above, jn), CARVE(w->change, jn);
    CARVE(w->columns, nm * nv), CARVE(w->upper, nv), CARVE(w->prices, nv), CARVE(w->values, nv);
    CARVE(w->matrix, nm * nm), CARVE(w->lu, nm * nm), CARVE(w->duals, nm), CARVE(w->w, nm), CARVE(w->rhs, nm);
#undef CARVE
    Py_ssize_t *ix = (Py_ssize_t *)(block + doubles * sizeof(double));
    w->pair = ix, w->basis = ix + nm, w->order = ix + 2 * nm, w->perm = ix + 3 * nm;
    char *c = (char *)(ix + indices);
    w->active = c, w->forced = c + nm, w->inside = c + 2 * nm, w->within = c + 3 * nm;
    w->deviated = c + 4 * nm, w->at_upper = c + 4 * nm + jn;
    return 1;
}

static PyObject *k_contact_sweep(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 34, "contact_sweep")) return NULL;
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    SweepWork work = {0};
    SweepArm a = {0};
    static const char *pose_names[12] = {"start_rotations", "start_origins", "start_end_effector",
                                         "start_axis_distance", "start_axis_parameter", "start_core_parameter",
                                         "end_rotations", "end_origins", "end_end_effector", "end_axis_distance",
                                         "end_axis_parameter", "end_core_parameter"};
    const double *poses[12], *settings, *starts, *dirs;
    const char *valid;
    const long long *rows = take(&bufs, args[0], 'q', 0, -1, "rows");
    if (!rows) goto done;
    const Py_ssize_t nr = items_of(&bufs);
    if (!(a.len = take(&bufs, args[16], 'd', 0, -1, "lengths"))) goto done;
    const Py_ssize_t n = a.n = items_of(&bufs);
    a.j = 2 * n;
    const double *q0 = take(&bufs, args[1], 'd', 0, -1, "angles");
    if (!q0) goto done;
    const Py_ssize_t nb = n ? items_of(&bufs) / (2 * n) : 0;
    if (nb * 2 * n != items_of(&bufs)) {
        PyErr_SetString(PyExc_ValueError, "angles must have shape (B, N, 2)");
        goto done;
    }
    const double *radii = take(&bufs, args[26], 'd', 0, -1, "obstacle_radii");
    if (!radii) goto done;
    const Py_ssize_t m = a.m = nb ? items_of(&bufs) / nb : 0;
    if (m * nb != items_of(&bufs)) {
        PyErr_SetString(PyExc_ValueError, "obstacle_radii must have shape (B, M)");
        goto done;
    }
    const Py_ssize_t pose_items[6] = {9 * n, 3 * n, 3, n * m, n * m, n * m};
    for (int i = 0; i < 12; i++)
        if (!(poses[i] = take(&bufs, args[4 + i], 'd', 0, nb * pose_items[i % 6], pose_names[i]))) goto done;
    const double *v = take(&bufs, args[2], 'd', 0, nb * n * 2, "velocities");
    const char *locked = v ? take(&bufs, args[3], '?', 0, nb * n, "locked") : NULL;
    if (!locked || !(a.base_r = take(&bufs, args[17], 'd', 0, 9, "base_rotation")) ||
        !(a.base_p = take(&bufs, args[18], 'd', 0, 3, "base_position")) ||
        !(a.link_r = take(&bufs, args[19], 'd', 0, n, "link_radii")) ||
        !(a.limit = take(&bufs, args[20], 'd', 0, n, "joint_limit")) ||
        !(a.vmax = take(&bufs, args[21], 'd', 0, n, "max_velocity")) ||
        !(a.cost = take(&bufs, args[22], 'd', 0, 2 * n, "torque_cost")) ||
        !(settings = take(&bufs, args[23], 'd', 0, 11, "settings")) ||
        !(starts = take(&bufs, args[24], 'd', 0, nb * m * 3, "starts")) ||
        !(dirs = take(&bufs, args[25], 'd', 0, nb * m * 3, "directions")) ||
        !(valid = take(&bufs, args[27], '?', 0, nb * m, "valid")))
        goto done;
    double *angles = take(&bufs, args[28], 'd', 1, nr * n * 2, "angles_out");
    double *velocities = angles ? take(&bufs, args[29], 'd', 1, nr * n * 2, "velocities_out") : NULL;
    char *touched = velocities ? take(&bufs, args[30], '?', 1, nr * n * m, "touched_out") : NULL;
    char *constrained = touched ? take(&bufs, args[31], '?', 1, nr, "constrained_out") : NULL;
    if (!constrained) goto done;
    double *waypoints = NULL;
    long long *recorded = NULL;
    Py_ssize_t capacity = 0;
    if (args[32] != Py_None) {
        if (!(waypoints = take(&bufs, args[32], 'd', 1, -1, "waypoints_out"))) goto done;
        capacity = nr ? items_of(&bufs) / (nr * 2 * n) : 0;
        if (!(recorded = take(&bufs, args[33], 'q', 1, nr, "counts_out"))) goto done;
    }
    for (Py_ssize_t r = 0; r < nr; r++)
        if (rows[r] < 0 || rows[r] >= nb) {
            PyErr_Format(PyExc_IndexError, "row %lld outside the batch of %zd", rows[r], nb);
            goto done;
        }
    a.dt = settings[0], a.margin = settings[1], a.hold = settings[2], a.travel = settings[3];
    a.growth = settings[4], a.slack = settings[5], a.max_substeps = (int)settings[6];
    a.max_retries = (int)settings[7], a.infeasible = settings[8], a.pivots = (int)settings[9];
    a.tolerance = settings[10];
    if (nr && !sweep_work(&work, n, m)) goto done;
    for (Py_ssize_t r = 0; r < nr; r++) {
        const Py_ssize_t k = (Py_ssize_t)rows[r];
        a.starts = starts + 3 * m * k, a.dirs = dirs + 3 * m * k, a.radii = radii + m * k, a.valid = valid + m * k;
        sweep_take_pose(&a, poses, k, &work.pose);
        sweep_take_pose(&a, poses + 6, k, &work.next);
        sweep_one(&a, &work, q0 + 2 * n * k, v + 2 * n * k, locked + n * k, angles + 2 * n * r,
                  velocities + 2 * n * r, touched + n * m * r, constrained + r,
                  waypoints ? waypoints + capacity * 2 * n * r : NULL, capacity, recorded ? recorded + r : NULL);
    }
    result = Py_NewRef(Py_None);
done:
    free(work.memory);
    release(&bufs);
    return result;
}

/* ---- relay -----------------------------------------------------------------------------------
 * relay(goal (B,N,6), goal_stamp (B,N) int64, down_blocks (B,N,K,9), down_stamps (B,N,K) int64,
 *       up_blocks (B,N,K,9), up_stamps (B,N,K) int64,
 *       ring_goal (B,S,N,6), ring_goal_stamp (B,S,N) int64, ring_down_blocks (B,S,N,K,9),
 *       ring_down_stamps (B,S,N,K) int64, ring_rotations (B,S,N,3,3), ring_down_lost (B,S,N) bool,
 *       ring_up_blocks (B,S,N,K,9), ring_up_stamps (B,S,N,K) int64, ring_up_lost (B,S,N) bool,
 *       proximity (B,N) bool, obstacle_point (B,N,3), obstacle_distance (B,N), rotations (B,N,3,3),
 *       goal_from_end_effector (B,3), lengths (N,), step (B,) int64,
 *       lost (B,2,N) bool, delivered (B,) bool, write, due, rounds, quantum)
 * One control step of the chain of module processors of B arms (mdc_env.comms.ChainObserver;
 * numpy reference ChainObserver._relay_numpy): with latency (rounds < 0) the messages of ring slot
 * `due` are delivered, then every module sends into slot `write`; without (rounds = N - 1, write =
 * due) every module sends and every message is delivered, `rounds` times. quantum <= 0: exact. */
typedef struct {
    Py_ssize_t n, k, s;
    double *goal, *down_blocks, *up_blocks;
    long long *goal_stamp, *down_stamps, *up_stamps;
    double *ring_goal, *ring_down_blocks, *ring_rotations, *ring_up_blocks;
    long long *ring_goal_stamp, *ring_down_stamps, *ring_up_stamps;
    char *ring_down_lost, *ring_up_lost;
    const char *proximity;
    const double *point, *distance, *rotations, *tip_goal, *lengths;
    const long long *step;
    const char *lost, *delivered;
    double quantum;
} Relay;

static double quantised(double x, double q) { return q > 0.0 ? nearbyint(x / q) * q : x; }

/* numpy's maximum and minimum (the first argument when it is NaN). */
static double np_maximum(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static double np_minimum(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

/* Module m's own reading as a neighbour block (ChainObserver._own_blocks). */
static void own_block(const Relay *r, Py_ssize_t m, double length, double *out) {
    const int fires = r->proximity[m] != 0;
    const double *p = r->point + 3 * m;
    out[0] = 1.0;
    out[1] = fires ? 1.0 : 0.0;
    out[2] = 0.0, out[3] = 0.0;
    out[4] = fires ? np_minimum(np_maximum(p[2], 0.0), length) : 0.0;
    for (int c = 0; c < 3; c++) out[5 + c] = fires ? p[c] : 0.0;
    out[8] = r->distance[m];
}

/* Module j of arm b sends its messages into ring slot `slot`. */
static void relay_send(const Relay *r, Py_ssize_t b, Py_ssize_t slot) {
    const Py_ssize_t n = r->n, k = r->k, s = r->s, blk = 9 * k;
    for (Py_ssize_t j = 0; j < n; j++) {
        const Py_ssize_t at = (b * s + slot) * n + j; /* (b, slot, j) */
        double *g = r->ring_goal + 6 * at;
        if (j == n - 1) {
            const double l = r->lengths[j];
            const double *e = r->tip_goal + 3 * b;
            g[0] = 0.0, g[1] = 0.0, g[2] = l;
            g[3] = 0.0 + e[0], g[4] = 0.0 + e[1], g[5] = l + e[2];
            r->ring_goal_stamp[at] = r->step[b];
        } else {
            memcpy(g, r->goal + 6 * (b * n + j), 6 * sizeof(double));
            r->ring_goal_stamp[at] = r->goal_stamp[b * n + j];
        }
        for (int c = 0; c < 6; c++) g[c] = quantised(g[c], r->quantum);
        memcpy(r->ring_rotations + 9 * at, r->rotations + 9 * (b * n + j), 9 * sizeof(double));
        r->ring_down_lost[at] = r->lost[(2 * b) * n + j];
        r->ring_up_lost[at] = r->lost[(2 * b + 1) * n + j];
        if (!k) continue;
        for (int dir = 0; dir < 2; dir++) {
            const double *held = (dir ? r->up_blocks : r->down_blocks) + blk * (b * n + j);
            const long long *held_stamps = (dir ? r->up_stamps : r->down_stamps) + k * (b * n + j);
            double *out = (dir ? r->ring_up_blocks : r->ring_down_blocks) + blk * at;
            long long *out_stamps = (dir ? r->ring_up_stamps : r->ring_down_stamps) + k * at;
            own_block(r, b * n + j, r->lengths[j], out);
            memcpy(out + 9, held, 9 * (k - 1) * sizeof(double));
            out_stamps[0] = r->step[b];
            memcpy(out_stamps + 1, held_stamps, (k - 1) * sizeof(long long));
            for (Py_ssize_t h = 0; h < k; h++)
                for (int c = 2; c < 9; c++) out[9 * h + c] = quantised(out[9 * h + c], r->quantum);
        }
    }
}

/* R p (+ offset z) or R^T (p - offset z), term by term as the numpy reference sums them. */
static void map_point(const double *rot, const double *p, double offset_z, int inverse, double *out) {
    if (inverse) {
        const double x = p[0] - 0.0, y = p[1] - 0.0, z = p[2] - offset_z;
        for (int c = 0; c < 3; c++) out[c] = x * rot[c] + y * rot[3 + c] + z * rot[6 + c];
    } else {
        for (int c = 0; c < 3; c++) out[c] = p[0] * rot[3 * c] + p[1] * rot[3 * c + 1] + p[2] * rot[3 * c + 2];
        out[0] += 0.0, out[1] += 0.0, out[2] += offset_z;
    }
}

/* The held neighbour blocks `held` take the sent ones, points mapped where they fire. */
static void receive_blocks(const double *sent, double *held, Py_ssize_t k, const double *rot, double offset_z,
                           int inverse) {
    memcpy(held, sent, 9 * k * sizeof(double));
    for (Py_ssize_t h = 0; h < k; h++) {
        if (!(sent[9 * h + 1] > 0.5)) continue;
        map_point(rot, sent + 9 * h + 2, offset_z, inverse, held + 9 * h + 2);
        map_point(rot, sent + 9 * h + 5, offset_z, inverse, held + 9 * h + 5);
    }
}

/* Every message of ring slot `slot` of arm b that was not lost reaches its neighbour. */
static void relay_deliver(const Relay *r, Py_ssize_t b, Py_ssize_t slot) {
    const Py_ssize_t n = r->n, k = r->k, s = r->s, blk = 9 * k;
    if (!r->delivered[b]) return;
    for (Py_ssize_t i = 0; i + 1 < n; i++) { /* towards the base: i from i + 1 */
        const Py_ssize_t at = (b * s + slot) * n + i + 1;
        if (r->ring_down_lost[at]) continue;
        const double *rot = r->ring_rotations + 9 * at, *sent = r->ring_goal + 6 * at;
        const double l = r->lengths[i];
        double *g = r->goal + 6 * (b * n + i);
        map_point(rot, sent, l, 0, g);
        map_point(rot, sent + 3, l, 0, g + 3);
        r->goal_stamp[b * n + i] = r->ring_goal_stamp[at];
        if (!k) continue;
        receive_blocks(r->ring_down_blocks + blk * at, r->down_blocks + blk * (b * n + i), k, rot, l, 0);
        memcpy(r->down_stamps + k * (b * n + i), r->ring_down_stamps + k * at, k * sizeof(long long));
    }
    if (!k) return;
    for (Py_ssize_t i = 1; i < n; i++) { /* towards the end effector: i from i - 1, by i's own angles */
        const Py_ssize_t at = (b * s + slot) * n + i - 1;
        if (r->ring_up_lost[at]) continue;
        receive_blocks(r->ring_up_blocks + blk * at, r->up_blocks + blk * (b * n + i), k,
                       r->rotations + 9 * (b * n + i), r->lengths[i - 1], 1);
        memcpy(r->up_stamps + k * (b * n + i), r->ring_up_stamps + k * at, k * sizeof(long long));
    }
}

static PyObject *k_relay(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 28, "relay")) return NULL;
    const Py_ssize_t write = PyLong_AsSsize_t(args[24]), due = PyLong_AsSsize_t(args[25]);
    const Py_ssize_t rounds = PyLong_AsSsize_t(args[26]);
    const double quantum = PyFloat_AsDouble(args[27]);
    if (PyErr_Occurred()) return NULL;
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    Relay r;
    r.step = take(&bufs, args[21], 'q', 0, -1, "step");
    if (!r.step) goto done;
    const Py_ssize_t nb = items_of(&bufs);
    r.lengths = take(&bufs, args[20], 'd', 0, -1, "lengths");
    if (!r.lengths) goto done;
    r.n = items_of(&bufs);
    const Py_ssize_t n = r.n;
    r.ring_down_lost = take(&bufs, args[11], '?', 1, -1, "ring_down_lost");
    if (!r.ring_down_lost) goto done;
    r.s = (nb && n) ? items_of(&bufs) / (nb * n) : 0;
    r.down_stamps = take(&bufs, args[3], 'q', 1, -1, "down_stamps");
    if (!r.down_stamps) goto done;
    r.k = (nb && n) ? items_of(&bufs) / (nb * n) : 0;
    const Py_ssize_t k = r.k, s = r.s, bn = nb * n, bsn = nb * s * n;
    if (write < 0 || write >= s || due < 0 || due >= s) {
        PyErr_SetString(PyExc_ValueError, "relay: ring slots out of range");
        goto done;
    }
#define TAKE(field, index, kind, w, count) \
    r.field = take(&bufs, args[index], kind, w, count, #field); \
    if (!r.field) goto done
    TAKE(goal, 0, 'd', 1, bn * 6);
    TAKE(goal_stamp, 1, 'q', 1, bn);
    TAKE(down_blocks, 2, 'd', 1, bn * k * 9);
    TAKE(up_blocks, 4, 'd', 1, bn * k * 9);
    TAKE(up_stamps, 5, 'q', 1, bn * k);
    TAKE(ring_goal, 6, 'd', 1, bsn * 6);
    TAKE(ring_goal_stamp, 7, 'q', 1, bsn);
    TAKE(ring_down_blocks, 8, 'd', 1, bsn * k * 9);
    TAKE(ring_down_stamps, 9, 'q', 1, bsn * k);
    TAKE(ring_rotations, 10, 'd', 1, bsn * 9);
    TAKE(ring_up_blocks, 12, 'd', 1, bsn * k * 9);
    TAKE(ring_up_stamps, 13, 'q', 1, bsn * k);
    TAKE(ring_up_lost, 14, '?', 1, bsn);
    TAKE(proximity, 15, '?', 0, bn);
    TAKE(point, 16, 'd', 0, bn * 3);
    TAKE(distance, 17, 'd', 0, bn);
    TAKE(rotations, 18, 'd', 0, bn * 9);
    TAKE(tip_goal, 19, 'd', 0, nb * 3);
    TAKE(lost, 22, '?', 0, nb * 2 * n);
    TAKE(delivered, 23, '?', 0, nb);
#undef TAKE
    r.quantum = quantum;
    for (Py_ssize_t b = 0; b < nb; b++) {
        if (rounds < 0) {
            relay_deliver(&r, b, due);
            relay_send(&r, b, write);
        } else {
            for (Py_ssize_t round = 0; round < rounds; round++) {
                relay_send(&r, b, write);
                relay_deliver(&r, b, due);
            }
        }
    }
    result = Py_NewRef(Py_None);
done:
    release(&bufs);
    return result;
}

/* ---- chain_observations ----------------------------------------------------------------------
 * chain_observations(base (B,N,18) float32, goal (B,N,6), goal_stamp (B,N) int64, down_blocks (B,N,K,9),
 *                    down_stamps (B,N,K) int64, up_blocks (B,N,K,9), up_stamps (B,N,K) int64,
 *                    angles (B,N,2), proximity (B,N) bool, obstacle_point (B,N,3), obstacle_distance (B,N),
 *                    goal_from_end_effector (B,3), lengths (N,), step (B,) int64, control_dt, max_age,
 *                    ages (bool), out (B,N,D) float32)
 * The observations the chain of module processors builds (numpy reference
 * ChainObserver._assemble_numpy): the exact observation `base` with the held ^iP_a, ^iP_d, the measured
 * angles (wrapped into [-pi, pi]) and proximity readings, the neighbour blocks and, with `ages`, their ages. */
static double wrapped_angle(double a) {
    if (!(fabs(a) > M_PI)) return a;
    const double b = 2.0 * M_PI;
    double mod = fmod(a + M_PI, b); /* numpy's remainder: the sign of the divisor */
    if (mod) {
        if ((b < 0) != (mod < 0)) mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod - M_PI;
}

static double age_of(long long steps, double dt, double max_age) {
    const double age = (double)steps * dt;
    return age <= max_age ? age : max_age;
}

static PyObject *k_chain_observations(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!check_nargs(nargs, 18, "chain_observations")) return NULL;
    const double dt = PyFloat_AsDouble(args[14]), max_age = PyFloat_AsDouble(args[15]);
    const int ages = PyObject_IsTrue(args[16]);
    if (PyErr_Occurred() || ages < 0) return NULL;
    NEW_BUFFERS(bufs);
    PyObject *result = NULL;
    const long long *step = take(&bufs, args[13], 'q', 0, -1, "step");
    if (!step) goto done;
    const Py_ssize_t nb = items_of(&bufs);
    const double *lengths = take(&bufs, args[12], 'd', 0, -1, "lengths");
    if (!lengths) goto done;
    const Py_ssize_t n = items_of(&bufs), bn = nb * n;
    const long long *down_stamps = take(&bufs, args[4], 'q', 0, -1, "down_stamps");
    if (!down_stamps) goto done;
    const Py_ssize_t k = bn ? items_of(&bufs) / bn : 0;
    const float *base = take(&bufs, args[0], 'f', 0, bn * 18, "base");
    const double *goal = base ? take(&bufs, args[1], 'd', 0, bn * 6, "goal") : NULL;
    const long long *goal_stamp = goal ? take(&bufs, args[2], 'q', 0, bn, "goal_stamp") : NULL;
    const double *down_blocks = goal_stamp ? take(&bufs, args[3], 'd', 0, bn * k * 9, "down_blocks") : NULL;
    const double *up_blocks = down_blocks ? take(&bufs, args[5], 'd', 0, bn * k * 9, "up_blocks") : NULL;
    const long long *up_stamps = up_blocks ? take(&bufs, args[6], 'q', 0, bn * k, "up_stamps") : NULL;
    const double *angles = up_stamps ? take(&bufs, args[7], 'd', 0, bn * 2, "angles") : NULL;
    const char *proximity = angles ? take(&bufs, args[8], '?', 0, bn, "proximity") : NULL;
    const double *point = proximity ? take(&bufs, args[9], 'd', 0, bn * 3, "obstacle_point") : NULL;
    const double *distance = point ? take(&bufs, args[10], 'd', 0, bn, "obstacle_distance") : NULL;
    const double *tip_goal = distance ? take(&bufs, args[11], 'd', 0, nb * 3, "goal_from_end_effector") : NULL;
    const Py_ssize_t width = 18 + 18 * k, dim = width + (ages ? 1 + 2 * k : 0);
    float *out = tip_goal ? take(&bufs, args[17], 'f', 1, bn * dim, "out") : NULL;
    if (!out) goto done;
    for (Py_ssize_t b = 0; b < nb; b++) {
        for (Py_ssize_t i = 0; i < n; i++) {
            const Py_ssize_t m = b * n + i;
            float *o = out + dim * m;
            memcpy(o, base + 18 * m, 18 * sizeof(float));
            if (i == n - 1) {
                const double l = lengths[i];
                const double *e = tip_goal + 3 * b;
                o[0] = 0.0f, o[1] = 0.0f, o[2] = (float)l;
                o[3] = (float)(0.0 + e[0]), o[4] = (float)(0.0 + e[1]), o[5] = (float)(l + e[2]);
            } else {
                for (int c = 0; c < 6; c++) o[c] = (float)goal[6 * m + c];
            }
            o[6] = (float)wrapped_angle(angles[2 * m]);
            o[7] = (float)wrapped_angle(angles[2 * m + 1]);
            const int fires = proximity[m] != 0;
            o[10] = fires ? 1.0f : 0.0f;
            for (int c = 0; c < 3; c++) o[11 + c] = fires ? (float)point[3 * m + c] : 0.0f;
            o[14] = (float)distance[m];
            for (Py_ssize_t x = 0; x < 9 * k; x++) {
                o[18 + x] = (float)down_blocks[9 * k * m + x];
                o[18 + 9 * k + x] = (float)up_blocks[9 * k * m + x];
            }
            if (!ages) continue;
            o[width] = (float)age_of(i == n - 1 ? 0 : step[b] - goal_stamp[m], dt, max_age);
            for (Py_ssize_t h = 0; h < k; h++) {
                const int down = down_blocks[9 * (k * m + h)] > 0.5, up = up_blocks[9 * (k * m + h)] > 0.5;
                o[width + 1 + h] = (float)age_of(down ? step[b] - down_stamps[k * m + h] : 0, dt, max_age);
                o[width + 1 + k + h] = (float)age_of(up ? step[b] - up_stamps[k * m + h] : 0, dt, max_age);
            }
        }
    }
    result = Py_NewRef(Py_None);
done:
    release(&bufs);
    return result;
}

static PyMethodDef methods[] = {
    {"geometry", (PyCFunction)(void (*)(void))k_geometry, METH_FASTCALL, "Frames and link/obstacle geometry."},
    {"sense", (PyCFunction)(void (*)(void))k_sense, METH_FASTCALL, "Proximity sensing, distance, clearance."},
    {"read", (PyCFunction)(void (*)(void))k_read, METH_FASTCALL, "geometry() and sense() in one call."},
    {"observations", (PyCFunction)(void (*)(void))k_observations, METH_FASTCALL, "Agents' observations."},
    {"limit_velocity", (PyCFunction)(void (*)(void))k_limit_velocity, METH_FASTCALL, "Actuator limits."},
    {"reward", (PyCFunction)(void (*)(void))k_reward, METH_FASTCALL, "Team reward terms."},
    {"gather_actions", (PyCFunction)(void (*)(void))k_gather_actions, METH_FASTCALL, "Action dict to array."},
    {"all_within", (PyCFunction)(void (*)(void))k_all_within, METH_FASTCALL, "|values| <= bounds elementwise."},
    {"contact_sweep", (PyCFunction)(void (*)(void))k_contact_sweep, METH_FASTCALL, "Kinematic steps through contacts."},
    {"relay", (PyCFunction)(void (*)(void))k_relay, METH_FASTCALL, "One step of the chain of module processors."},
    {"chain_observations", (PyCFunction)(void (*)(void))k_chain_observations, METH_FASTCALL,
     "The chain's observations."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "mdc_env._kernels",
    "Compiled kernels of mdc_env (numpy references in mdc_env.core, .actuators, .sim.kinematic, .comms).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    import_array();
    return PyModule_Create(&module);
}
