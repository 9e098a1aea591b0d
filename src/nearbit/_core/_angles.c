/*
 * _angles.c: the thin CPython layer over nb_angles (C API + buffer protocol, no numpy headers).
 *
 * Inputs are taken through numpy.asarray(x, "float64", "C") and read as C-contiguous float64
 * buffers; outputs are allocated with numpy.empty; every loop over rows runs without the GIL.
 * Array functions work over any leading shape (..., k) as their Python references do.
 *
 * Module functions (stateless; the Python function of the same name is the reference):
 *   wrap_2pi(a) -> a                                    formulas.wrap_2pi
 *   quat_multiply(p, q) -> (..., 4)                     rotations.quat_multiply (same shapes)
 *   dcm_from_quat(q) -> (..., 3, 3)                     rotations.dcm_from_quat
 *   quat_from_rotvec(rv) -> (..., 4)                    rotations.quat_from_rotvec
 *   angles_from_quat(q) -> (inc, azi, gtf)              rotations.angles_from_quat
 *   attitude_angles(q, field_ned_ut) -> (inc, azi, gtf, mtf)   PaperPipeline._finish's first lines
 *   toolface_offset(inc, azi_mag, dip) -> delta         formulas.toolface_offset
 *   survey_angles(g, b) -> dict                         formulas.survey_angles
 *   angle_sigmas(q, p_att, field_ned_ut, eps=1e-6, tilt_floor_rad=0.0, heading_floor_rad=0.0) -> (n, 4)
 *                                                               kf1.angle_sigmas
 *       (eps accepted and unused, as in the reference: the Jacobian is in closed form)
 *   chol3(a) -> (l (..., 3, 3), ok (...) bool)          lower Cholesky factor (numpy.linalg.cholesky's role)
 *   eigh3(a) -> (w (..., 3), v (..., 3, 3))             the Jacobi solver (numpy.linalg.eigh's role)
 *   near_vertical(inc, inc_sigma, vertical_inc_deg) -> bool    toolface.near_vertical
 *   along_field(inc, azi_mag, dip, along_field_deg) -> bool    toolface.along_field
 * In the functions of several arrays each further array has the first one's shape or one
 * element (broadcast).
 *
 * Types (extension types owning their C state, nb_toolface_state / nb_direct_state):
 *   DynamicToolface(dip_deg, vertical_inc_deg=1.0, along_field_deg=3.0)
 *       update(inc, azi_mag, mtf, gtf_fallback, inc_sigma=None) -> gtf
 *       batch(inc, azi_mag, mtf, gtf_fallback, inc_sigma=None) -> (gtf, vertical, along)
 *   DirectSurvey(declination_deg=0.0, gravity=9.80665, total_ut=nan, dip_deg=nan,
 *                vertical_inc_deg=1.0, along_field_deg=3.0, gravity_mg=3.0, total_field_nt=300.0,
 *                qc_dip_deg=0.45, rest_rate_rad_s=0.03)
 *       update(acc, mag) -> (inc, azi, gtf, mtf);  batch(acc, mag) -> four (n,) arrays
 *       update_row(acc, mag, gyr, unusable=False) -> (inc, azi, gtf, mtf, reasons)
 *       batch_rows(acc, mag, gyr, unusable=None) -> (inc, azi, gtf, mtf, reasons (n,) uint8)
 *   both: state() -> bytes, restore(bytes), sizeof_state() (also on the class).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nb_py.h"
#include <string.h>

#include "nb_angles.h"

#ifdef NB_SINGLE
#error "the binding exchanges float64 buffers: build it without NB_SINGLE"
#endif

static PyObject *np_empty, *np_asarray, *str_float64, *str_bool, *str_uint8, *str_c;

/* ------------------------------------------------------------------ buffers */
#define MAX_DIM 32

typedef struct {
    PyObject *arr;
    Py_buffer v;
    int held;
    int lead;              /* leading dimensions (before the fixed trailing ones) */
    Py_ssize_t rows;       /* product of the leading dimensions */
    const double *p;
} in_t;

typedef struct {
    PyObject *arr;
    Py_buffer v;
    int held;
    void *p;
} out_t;

static void in_init(in_t *b) {
    b->arr = NULL;
    b->held = 0;
    b->p = NULL;
    b->rows = 0;
    b->lead = 0;
}

static void out_init(out_t *b) {
    b->arr = NULL;
    b->held = 0;
    b->p = NULL;
}

static void in_release(in_t *b) {
    if (b->held) PyBuffer_Release(&b->v);
    b->held = 0;
    Py_CLEAR(b->arr);
}

/* the buffer only (the array is kept as the result) */
static void out_release(out_t *b) {
    if (b->held) PyBuffer_Release(&b->v);
    b->held = 0;
}

static void out_discard(out_t *b) {
    out_release(b);
    Py_CLEAR(b->arr);
}

/* obj as a C-contiguous float64 array of shape (..., t0[, t1]) (ntail trailing dims) */
static int in_get(PyObject *obj, in_t *b, int ntail, Py_ssize_t t0, Py_ssize_t t1, const char *what) {
    int nd, i;
    b->arr = PyObject_CallFunctionObjArgs(np_asarray, obj, str_float64, str_c, NULL);
    if (b->arr == NULL) return -1;
    if (PyObject_GetBuffer(b->arr, &b->v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    b->held = 1;
    if (!nb_py_is_native(&b->v, 'd', 8)) {
        PyErr_Format(PyExc_ValueError, "%s: expected float64 values", what);
        return -1;
    }
    nd = b->v.ndim;
    if (nd > MAX_DIM - 2 || nd < ntail || (ntail >= 1 && b->v.shape[nd - ntail] != t0) ||
        (ntail == 2 && b->v.shape[nd - 1] != t1)) {
        if (ntail == 1)
            PyErr_Format(PyExc_ValueError, "%s: expected shape (..., %zd)", what, t0);
        else if (ntail == 2)
            PyErr_Format(PyExc_ValueError, "%s: expected shape (..., %zd, %zd)", what, t0, t1);
        else
            PyErr_Format(PyExc_ValueError, "%s: too many dimensions", what);
        return -1;
    }
    b->lead = nd - ntail;
    b->rows = 1;
    for (i = 0; i < b->lead; ++i) b->rows *= b->v.shape[i];
    b->p = (const double *)b->v.buf;
    return 0;
}

/* same leading shape as the reference input, or (with may_broadcast) one row */
static int in_match(const in_t *ref, const in_t *b, int may_broadcast, const char *what) {
    int i;
    if (may_broadcast && b->rows == 1) return 0;
    if (b->lead == ref->lead) {
        for (i = 0; i < b->lead; ++i)
            if (b->v.shape[i] != ref->v.shape[i]) break;
        if (i == b->lead) return 0;
    }
    PyErr_Format(PyExc_ValueError, "%s: expected the leading shape of the first argument%s", what,
                 may_broadcast ? " (or a single value)" : "");
    return -1;
}

/* numpy.empty(like's leading shape + extra dims, dtype) */
static int out_new(out_t *b, const in_t *like, int nextra, Py_ssize_t e0, Py_ssize_t e1, PyObject *dtype) {
    PyObject *shape;
    int i, n = like->lead + nextra;
    shape = PyTuple_New(n);
    if (shape == NULL) return -1;
    for (i = 0; i < like->lead; ++i) PyTuple_SET_ITEM(shape, i, PyLong_FromSsize_t(like->v.shape[i]));
    if (nextra >= 1) PyTuple_SET_ITEM(shape, like->lead, PyLong_FromSsize_t(e0));
    if (nextra == 2) PyTuple_SET_ITEM(shape, like->lead + 1, PyLong_FromSsize_t(e1));
    for (i = 0; i < n; ++i)
        if (PyTuple_GET_ITEM(shape, i) == NULL) {
            Py_DECREF(shape);
            return -1;
        }
    b->arr = PyObject_CallFunctionObjArgs(np_empty, shape, dtype, NULL);
    Py_DECREF(shape);
    if (b->arr == NULL) return -1;
    if (PyObject_GetBuffer(b->arr, &b->v, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) return -1;
    b->held = 1;
    b->p = b->v.buf;
    return 0;
}

/* value k of an input of one row or of the reference's rows */
#define AT(b, k) ((b).rows == 1 ? (b).p[0] : (b).p[(k)])

/* ------------------------------------------------------------------ module functions */
static PyObject *f_wrap_2pi(PyObject *self, PyObject *arg) {
    in_t a;
    out_t o;
    Py_ssize_t k;
    (void)self;
    in_init(&a);
    out_init(&o);
    if (in_get(arg, &a, 0, 0, 0, "a") < 0 || out_new(&o, &a, 0, 0, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a.rows; ++k) ((double *)o.p)[k] = nb_wrap_2pi(a.p[k]);
    Py_END_ALLOW_THREADS
    in_release(&a);
    out_release(&o);
    return o.arr;
fail:
    in_release(&a);
    out_discard(&o);
    return NULL;
}

static PyObject *f_quat_multiply(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    in_t p, q;
    out_t o;
    Py_ssize_t k;
    (void)self;
    in_init(&p);
    in_init(&q);
    out_init(&o);
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "quat_multiply(p, q)");
        return NULL;
    }
    if (in_get(args[0], &p, 1, 4, 0, "p") < 0 || in_get(args[1], &q, 1, 4, 0, "q") < 0 ||
        in_match(&p, &q, 0, "q") < 0 || out_new(&o, &p, 1, 4, 0, str_float64) < 0)
        goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < p.rows; ++k) nb_quat_multiply(p.p + 4 * k, q.p + 4 * k, (double *)o.p + 4 * k);
    Py_END_ALLOW_THREADS
    in_release(&p);
    in_release(&q);
    out_release(&o);
    return o.arr;
fail:
    in_release(&p);
    in_release(&q);
    out_discard(&o);
    return NULL;
}

static PyObject *f_dcm_from_quat(PyObject *self, PyObject *arg) {
    in_t q;
    out_t o;
    Py_ssize_t k;
    (void)self;
    in_init(&q);
    out_init(&o);
    if (in_get(arg, &q, 1, 4, 0, "q") < 0 || out_new(&o, &q, 2, 3, 3, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < q.rows; ++k) nb_dcm_from_quat(q.p + 4 * k, (double *)o.p + 9 * k);
    Py_END_ALLOW_THREADS
    in_release(&q);
    out_release(&o);
    return o.arr;
fail:
    in_release(&q);
    out_discard(&o);
    return NULL;
}

static PyObject *f_quat_from_rotvec(PyObject *self, PyObject *arg) {
    in_t r;
    out_t o;
    Py_ssize_t k;
    (void)self;
    in_init(&r);
    out_init(&o);
    if (in_get(arg, &r, 1, 3, 0, "rv") < 0 || out_new(&o, &r, 1, 4, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < r.rows; ++k) nb_quat_from_rotvec(r.p + 3 * k, (double *)o.p + 4 * k);
    Py_END_ALLOW_THREADS
    in_release(&r);
    out_release(&o);
    return o.arr;
fail:
    in_release(&r);
    out_discard(&o);
    return NULL;
}

/* a tuple of n output arrays (references stolen), or NULL */
static PyObject *tuple_of(out_t *o, int n) {
    PyObject *t = PyTuple_New(n);
    int i;
    for (i = 0; i < n; ++i) out_release(&o[i]);
    if (t == NULL) {
        for (i = 0; i < n; ++i) Py_CLEAR(o[i].arr);
        return NULL;
    }
    for (i = 0; i < n; ++i) {
        PyTuple_SET_ITEM(t, i, o[i].arr);
        o[i].arr = NULL;
    }
    return t;
}

static PyObject *f_angles_from_quat(PyObject *self, PyObject *arg) {
    in_t q;
    out_t o[3];
    Py_ssize_t k;
    int i;
    (void)self;
    in_init(&q);
    for (i = 0; i < 3; ++i) out_init(&o[i]);
    if (in_get(arg, &q, 1, 4, 0, "q") < 0) goto fail;
    for (i = 0; i < 3; ++i)
        if (out_new(&o[i], &q, 0, 0, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < q.rows; ++k)
        nb_angles_from_quat(q.p + 4 * k, (double *)o[0].p + k, (double *)o[1].p + k, (double *)o[2].p + k);
    Py_END_ALLOW_THREADS
    in_release(&q);
    return tuple_of(o, 3);
fail:
    in_release(&q);
    for (i = 0; i < 3; ++i) out_discard(&o[i]);
    return NULL;
}

static PyObject *f_attitude_angles(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    in_t q, m;
    out_t o[4];
    Py_ssize_t k;
    int i;
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "attitude_angles(q, field_ned_ut)");
        return NULL;
    }
    in_init(&q);
    in_init(&m);
    for (i = 0; i < 4; ++i) out_init(&o[i]);
    if (in_get(args[0], &q, 1, 4, 0, "q") < 0 || in_get(args[1], &m, 1, 3, 0, "field_ned_ut") < 0) goto fail;
    if (m.lead != 0) {
        PyErr_SetString(PyExc_ValueError, "field_ned_ut: expected shape (3,)");
        goto fail;
    }
    for (i = 0; i < 4; ++i)
        if (out_new(&o[i], &q, 0, 0, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < q.rows; ++k) {
        double a[4];
        nb_attitude_angles(q.p + 4 * k, m.p, a);
        for (i = 0; i < 4; ++i) ((double *)o[i].p)[k] = a[i];
    }
    Py_END_ALLOW_THREADS
    in_release(&q);
    in_release(&m);
    return tuple_of(o, 4);
fail:
    in_release(&q);
    in_release(&m);
    for (i = 0; i < 4; ++i) out_discard(&o[i]);
    return NULL;
}

static PyObject *f_toolface_offset(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    in_t a[3];
    out_t o;
    Py_ssize_t k;
    int i;
    static const char *names[3] = {"inclination", "azimuth", "dip"};
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "toolface_offset(inclination_rad, magnetic_azimuth_rad, dip_rad)");
        return NULL;
    }
    for (i = 0; i < 3; ++i) in_init(&a[i]);
    out_init(&o);
    for (i = 0; i < 3; ++i)
        if (in_get(args[i], &a[i], 0, 0, 0, names[i]) < 0 || (i > 0 && in_match(&a[0], &a[i], 1, names[i]) < 0))
            goto fail;
    if (out_new(&o, &a[0], 0, 0, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a[0].rows; ++k) ((double *)o.p)[k] = nb_toolface_offset(a[0].p[k], AT(a[1], k), AT(a[2], k));
    Py_END_ALLOW_THREADS
    for (i = 0; i < 3; ++i) in_release(&a[i]);
    out_release(&o);
    return o.arr;
fail:
    for (i = 0; i < 3; ++i) in_release(&a[i]);
    out_discard(&o);
    return NULL;
}

static PyObject *f_survey_angles(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    static const char *keys[7] = {"inc", "azi_mag", "gtf", "mtf", "gtotal", "btotal", "dip"};
    in_t g, b;
    out_t o[7];
    Py_ssize_t k;
    int i;
    PyObject *d = NULL;
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "survey_angles(g, b)");
        return NULL;
    }
    in_init(&g);
    in_init(&b);
    for (i = 0; i < 7; ++i) out_init(&o[i]);
    if (in_get(args[0], &g, 1, 3, 0, "g") < 0 || in_get(args[1], &b, 1, 3, 0, "b") < 0 ||
        in_match(&g, &b, 0, "b") < 0)
        goto fail;
    for (i = 0; i < 7; ++i)
        if (out_new(&o[i], &g, 0, 0, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < g.rows; ++k) {
        nb_survey s;
        nb_survey_angles(g.p + 3 * k, b.p + 3 * k, &s);
        ((double *)o[0].p)[k] = s.inc;
        ((double *)o[1].p)[k] = s.azi_mag;
        ((double *)o[2].p)[k] = s.gtf;
        ((double *)o[3].p)[k] = s.mtf;
        ((double *)o[4].p)[k] = s.gtotal;
        ((double *)o[5].p)[k] = s.btotal;
        ((double *)o[6].p)[k] = s.dip;
    }
    Py_END_ALLOW_THREADS
    in_release(&g);
    in_release(&b);
    d = PyDict_New();
    if (d == NULL) goto fail;
    for (i = 0; i < 7; ++i) {
        out_release(&o[i]);
        if (PyDict_SetItemString(d, keys[i], o[i].arr) < 0) goto fail;
    }
    for (i = 0; i < 7; ++i) Py_CLEAR(o[i].arr);
    return d;
fail:
    Py_XDECREF(d);
    in_release(&g);
    in_release(&b);
    for (i = 0; i < 7; ++i) out_discard(&o[i]);
    return NULL;
}

static PyObject *f_angle_sigmas(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"q", "p_att", "field_ned_ut", "eps", "tilt_floor_rad", "heading_floor_rad", NULL};
    PyObject *qo, *po, *mo;
    double eps = NB_ANGLE_SIGMAS_EPS, tilt = 0.0, heading = 0.0;
    in_t q, p, m;
    out_t o;
    Py_ssize_t k;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOO|ddd:angle_sigmas", kw, &qo, &po, &mo, &eps, &tilt, &heading))
        return NULL;
    in_init(&q);
    in_init(&p);
    in_init(&m);
    out_init(&o);
    if (in_get(qo, &q, 1, 4, 0, "q") < 0 || in_get(po, &p, 2, 3, 3, "p_att") < 0 ||
        in_get(mo, &m, 1, 3, 0, "field_ned_ut") < 0)
        goto fail;
    if (q.lead != 1 || p.lead != 1 || p.rows != q.rows || m.lead != 0) {
        PyErr_SetString(PyExc_ValueError, "angle_sigmas: expected q (n, 4), p_att (n, 3, 3), field_ned_ut (3,)");
        goto fail;
    }
    if (out_new(&o, &q, 1, 4, 0, str_float64) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < q.rows; ++k) nb_angle_sigmas(q.p + 4 * k, p.p + 9 * k, m.p, eps, tilt, heading, (double *)o.p + 4 * k);
    Py_END_ALLOW_THREADS
    in_release(&q);
    in_release(&p);
    in_release(&m);
    out_release(&o);
    return o.arr;
fail:
    in_release(&q);
    in_release(&p);
    in_release(&m);
    out_discard(&o);
    return NULL;
}

static PyObject *f_chol3(PyObject *self, PyObject *arg) {
    in_t a;
    out_t o[2];
    Py_ssize_t k;
    (void)self;
    in_init(&a);
    out_init(&o[0]);
    out_init(&o[1]);
    if (in_get(arg, &a, 2, 3, 3, "a") < 0 || out_new(&o[0], &a, 2, 3, 3, str_float64) < 0 ||
        out_new(&o[1], &a, 0, 0, 0, str_bool) < 0)
        goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a.rows; ++k)
        ((unsigned char *)o[1].p)[k] = (unsigned char)(nb_chol3(a.p + 9 * k, (double *)o[0].p + 9 * k) == 0);
    Py_END_ALLOW_THREADS
    in_release(&a);
    return tuple_of(o, 2);
fail:
    in_release(&a);
    out_discard(&o[0]);
    out_discard(&o[1]);
    return NULL;
}

static PyObject *f_eigh3(PyObject *self, PyObject *arg) {
    in_t a;
    out_t o[2];
    Py_ssize_t k;
    (void)self;
    in_init(&a);
    out_init(&o[0]);
    out_init(&o[1]);
    if (in_get(arg, &a, 2, 3, 3, "a") < 0 || out_new(&o[0], &a, 1, 3, 0, str_float64) < 0 ||
        out_new(&o[1], &a, 2, 3, 3, str_float64) < 0)
        goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a.rows; ++k) nb_eigh3(a.p + 9 * k, (double *)o[0].p + 3 * k, (double *)o[1].p + 9 * k);
    Py_END_ALLOW_THREADS
    in_release(&a);
    return tuple_of(o, 2);
fail:
    in_release(&a);
    out_discard(&o[0]);
    out_discard(&o[1]);
    return NULL;
}

static PyObject *f_near_vertical(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    in_t inc, sig;
    out_t o;
    Py_ssize_t k;
    double lim;
    int have_sig;
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "near_vertical(inc, inc_sigma, vertical_inc_deg)");
        return NULL;
    }
    lim = PyFloat_AsDouble(args[2]);
    if (lim == -1.0 && PyErr_Occurred()) return NULL;
    lim = lim * (NB_PI / 180.0);
    have_sig = args[1] != Py_None;
    in_init(&inc);
    in_init(&sig);
    out_init(&o);
    if (in_get(args[0], &inc, 0, 0, 0, "inc") < 0 ||
        (have_sig && (in_get(args[1], &sig, 0, 0, 0, "inc_sigma") < 0 || in_match(&inc, &sig, 1, "inc_sigma") < 0)) ||
        out_new(&o, &inc, 0, 0, 0, str_bool) < 0)
        goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < inc.rows; ++k)
        ((unsigned char *)o.p)[k] = (unsigned char)nb_near_vertical(inc.p[k], have_sig ? AT(sig, k) : NB_NAN, lim);
    Py_END_ALLOW_THREADS
    in_release(&inc);
    in_release(&sig);
    out_release(&o);
    return o.arr;
fail:
    in_release(&inc);
    in_release(&sig);
    out_discard(&o);
    return NULL;
}

static PyObject *f_along_field(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    static const char *names[3] = {"inc", "azi_mag", "dip"};
    in_t a[3];
    out_t o;
    Py_ssize_t k;
    double deg, cos_along;
    int i;
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "along_field(inc, azi_mag, dip, along_field_deg)");
        return NULL;
    }
    deg = PyFloat_AsDouble(args[3]);
    if (deg == -1.0 && PyErr_Occurred()) return NULL;
    cos_along = cos(deg * (NB_PI / 180.0));
    for (i = 0; i < 3; ++i) in_init(&a[i]);
    out_init(&o);
    for (i = 0; i < 3; ++i)
        if (in_get(args[i], &a[i], 0, 0, 0, names[i]) < 0 || (i > 0 && in_match(&a[0], &a[i], 1, names[i]) < 0))
            goto fail;
    if (out_new(&o, &a[0], 0, 0, 0, str_bool) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a[0].rows; ++k)
        ((unsigned char *)o.p)[k] = (unsigned char)nb_along_field(a[0].p[k], AT(a[1], k), AT(a[2], k), cos_along);
    Py_END_ALLOW_THREADS
    for (i = 0; i < 3; ++i) in_release(&a[i]);
    out_release(&o);
    return o.arr;
fail:
    for (i = 0; i < 3; ++i) in_release(&a[i]);
    out_discard(&o);
    return NULL;
}

/* ------------------------------------------------------------------ state() / restore() */
/* ------------------------------------------------------------------ DynamicToolface */
typedef struct {
    PyObject_HEAD
    nb_toolface_state st;
} ToolfaceObject;

static int tf_init(ToolfaceObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"dip_deg", "vertical_inc_deg", "along_field_deg", NULL};
    nb_toolface_settings s = NB_TOOLFACE_SETTINGS_DEFAULT;
    double dip;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "d|dd:DynamicToolface", kw, &dip, &s.vertical_inc_deg,
                                     &s.along_field_deg))
        return -1;
    nb_toolface_init(&self->st, &s, dip);
    return 0;
}

static PyObject *tf_update(ToolfaceObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"inc", "azi_mag", "mtf", "gtf_fallback", "inc_sigma", NULL};
    double inc, azi, mtf, fb, gtf;
    PyObject *sig = Py_None;
    double s = NB_NAN;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "dddd|O:update", kw, &inc, &azi, &mtf, &fb, &sig)) return NULL;
    if (sig != Py_None) {
        s = PyFloat_AsDouble(sig);
        if (s == -1.0 && PyErr_Occurred()) return NULL;
    }
    nb_toolface_update(&self->st, inc, azi, mtf, fb, s, &gtf, NULL, NULL);
    return PyFloat_FromDouble(gtf);
}

static PyObject *tf_batch(ToolfaceObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"inc", "azi_mag", "mtf", "gtf_fallback", "inc_sigma", NULL};
    static const char *names[5] = {"inc", "azi_mag", "mtf", "gtf_fallback", "inc_sigma"};
    PyObject *obj[5] = {NULL, NULL, NULL, NULL, Py_None};
    in_t a[5];
    out_t o[3];
    Py_ssize_t k;
    int i, have_sig;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOO|O:batch", kw, &obj[0], &obj[1], &obj[2], &obj[3], &obj[4]))
        return NULL;
    have_sig = obj[4] != Py_None;
    for (i = 0; i < 5; ++i) in_init(&a[i]);
    for (i = 0; i < 3; ++i) out_init(&o[i]);
    for (i = 0; i < (have_sig ? 5 : 4); ++i)
        if (in_get(obj[i], &a[i], 0, 0, 0, names[i]) < 0 || (i > 0 && in_match(&a[0], &a[i], 1, names[i]) < 0))
            goto fail;
    if (out_new(&o[0], &a[0], 0, 0, 0, str_float64) < 0 || out_new(&o[1], &a[0], 0, 0, 0, str_bool) < 0 ||
        out_new(&o[2], &a[0], 0, 0, 0, str_bool) < 0)
        goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a[0].rows; ++k) {
        int ve, al;
        nb_toolface_update(&self->st, a[0].p[k], AT(a[1], k), AT(a[2], k), AT(a[3], k),
                           have_sig ? AT(a[4], k) : NB_NAN, (double *)o[0].p + k, &ve, &al);
        ((unsigned char *)o[1].p)[k] = (unsigned char)ve;
        ((unsigned char *)o[2].p)[k] = (unsigned char)al;
    }
    Py_END_ALLOW_THREADS
    for (i = 0; i < 5; ++i) in_release(&a[i]);
    return tuple_of(o, 3);
fail:
    for (i = 0; i < 5; ++i) in_release(&a[i]);
    for (i = 0; i < 3; ++i) out_discard(&o[i]);
    return NULL;
}

static PyObject *tf_state(ToolfaceObject *self, PyObject *unused) {
    (void)unused;
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *tf_restore(ToolfaceObject *self, PyObject *arg) {
    if (nb_py_state_read(arg, &self->st, sizeof self->st, "DynamicToolface", 0) < 0) return NULL;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(tf_sizeof_state, nb_toolface_state)

static PyObject *tf_get(ToolfaceObject *self, void *which) {
    switch ((int)(Py_ssize_t)which) {
    case 0: return PyFloat_FromDouble(self->st.dip);
    case 1: return PyFloat_FromDouble(self->st.s.vertical_inc_deg);
    default: return PyFloat_FromDouble(self->st.s.along_field_deg);
    }
}

static PyMethodDef tf_methods[] = {
    {"update", (PyCFunction)(void (*)(void))tf_update, METH_VARARGS | METH_KEYWORDS,
     "update(inc, azi_mag, mtf, gtf_fallback, inc_sigma=None) -> gtf (rad, NaN near vertical)"},
    {"batch", (PyCFunction)(void (*)(void))tf_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(inc, azi_mag, mtf, gtf_fallback, inc_sigma=None) -> (gtf, near_vertical, along_field)"},
    {"state", (PyCFunction)tf_state, METH_NOARGS, "state() -> bytes of nb_toolface_state"},
    {"restore", (PyCFunction)tf_restore, METH_O, "restore(bytes): set the state from state()'s bytes"},
    {"sizeof_state", tf_sizeof_state, METH_NOARGS | METH_CLASS, "sizeof(nb_toolface_state) in bytes"},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef tf_getset[] = {
    {"dip", (getter)tf_get, NULL, "reference dip, rad", (void *)0},
    {"vertical_inc_deg", (getter)tf_get, NULL, "ToolfaceSettings.vertical_inc_deg", (void *)1},
    {"along_field_deg", (getter)tf_get, NULL, "ToolfaceSettings.along_field_deg", (void *)2},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject ToolfaceType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "nearbit._core._angles.DynamicToolface",
    .tp_basicsize = sizeof(ToolfaceObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "M7 (nb_toolface_*): DynamicToolface(dip_deg, vertical_inc_deg=1.0, along_field_deg=3.0)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)tf_init,
    .tp_methods = tf_methods,
    .tp_getset = tf_getset,
};

/* ------------------------------------------------------------------ DirectSurvey */
typedef struct {
    PyObject_HEAD
    nb_direct_state st;
} DirectObject;

static int ds_init(DirectObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"declination_deg", "gravity", "total_ut", "dip_deg", "vertical_inc_deg", "along_field_deg",
                         "gravity_mg", "total_field_nt", "qc_dip_deg", "rest_rate_rad_s", NULL};
    nb_direct_settings s = NB_DIRECT_SETTINGS_DEFAULT;
    double dec = 0.0, g = NB_G_STANDARD, f = NB_NAN, dip = NB_NAN;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "|dddddddddd:DirectSurvey", kw, &dec, &g, &f, &dip,
                                     &s.vertical_inc_deg, &s.along_field_deg, &s.gravity_mg, &s.total_field_nt,
                                     &s.dip_deg, &s.rest_rate_rad_s))
        return -1;
    nb_direct_init(&self->st, &s, dec, g, f, dip);
    return 0;
}

static int read3(PyObject *obj, double out[3], const char *what) {
    in_t a;
    in_init(&a);
    if (in_get(obj, &a, 1, 3, 0, what) < 0) goto fail;
    if (a.rows != 1 || a.lead != 0) {
        PyErr_Format(PyExc_ValueError, "%s: expected shape (3,)", what);
        goto fail;
    }
    memcpy(out, a.p, 3 * sizeof(double));
    in_release(&a);
    return 0;
fail:
    in_release(&a);
    return -1;
}

static PyObject *ds_update(DirectObject *self, PyObject *const *args, Py_ssize_t nargs) {
    double acc[3], mag[3], out[4];
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "update(acc, mag)");
        return NULL;
    }
    if (read3(args[0], acc, "acc") < 0 || read3(args[1], mag, "mag") < 0) return NULL;
    nb_direct_angles(&self->st, acc, mag, out);
    return Py_BuildValue("(dddd)", out[0], out[1], out[2], out[3]);
}

static PyObject *ds_update_row(DirectObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"acc", "mag", "gyr", "unusable", NULL};
    PyObject *ao, *mo, *go;
    int unusable = 0;
    double acc[3], mag[3], gyr[3], out[4];
    unsigned why;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOO|p:update_row", kw, &ao, &mo, &go, &unusable)) return NULL;
    if (read3(ao, acc, "acc") < 0 || read3(mo, mag, "mag") < 0 || read3(go, gyr, "gyr") < 0) return NULL;
    why = nb_direct_row(&self->st, acc, mag, gyr, unusable, out);
    return Py_BuildValue("(ddddI)", out[0], out[1], out[2], out[3], why);
}

/* batch (rows = 0: the angles only) and batch_rows (rows = 1) */
static PyObject *ds_batch_impl(DirectObject *self, PyObject *acc_o, PyObject *mag_o, PyObject *gyr_o,
                               PyObject *unusable_o, int rows) {
    in_t a, m, g;
    Py_buffer ub;
    int have_u = 0, i;
    out_t o[5];
    Py_ssize_t k;
    PyObject *u_arr = NULL;
    in_init(&a);
    in_init(&m);
    in_init(&g);
    for (i = 0; i < 5; ++i) out_init(&o[i]);
    if (in_get(acc_o, &a, 1, 3, 0, "acc") < 0 || in_get(mag_o, &m, 1, 3, 0, "mag") < 0 || in_match(&a, &m, 0, "mag") < 0)
        goto fail;
    if (rows) {
        if (in_get(gyr_o, &g, 1, 3, 0, "gyr") < 0 || in_match(&a, &g, 0, "gyr") < 0) goto fail;
        if (unusable_o != Py_None) {
            u_arr = PyObject_CallFunctionObjArgs(np_asarray, unusable_o, str_bool, str_c, NULL);
            if (u_arr == NULL || PyObject_GetBuffer(u_arr, &ub, PyBUF_C_CONTIGUOUS) < 0) goto fail;
            have_u = 1;
            if (ub.len != a.rows) {
                PyErr_Format(PyExc_ValueError, "unusable: expected %zd values", a.rows);
                goto fail;
            }
        }
    }
    for (i = 0; i < 4; ++i)
        if (out_new(&o[i], &a, 0, 0, 0, str_float64) < 0) goto fail;
    if (rows && out_new(&o[4], &a, 0, 0, 0, str_uint8) < 0) goto fail;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < a.rows; ++k) {
        double out[4];
        if (rows) {
            unsigned why = nb_direct_row(&self->st, a.p + 3 * k, m.p + 3 * k, g.p + 3 * k,
                                         have_u ? ((const unsigned char *)ub.buf)[k] != 0 : 0, out);
            ((unsigned char *)o[4].p)[k] = (unsigned char)why;
        } else {
            nb_direct_angles(&self->st, a.p + 3 * k, m.p + 3 * k, out);
        }
        for (i = 0; i < 4; ++i) ((double *)o[i].p)[k] = out[i];
    }
    Py_END_ALLOW_THREADS
    in_release(&a);
    in_release(&m);
    in_release(&g);
    if (have_u) PyBuffer_Release(&ub);
    Py_XDECREF(u_arr);
    return tuple_of(o, rows ? 5 : 4);
fail:
    in_release(&a);
    in_release(&m);
    in_release(&g);
    if (have_u) PyBuffer_Release(&ub);
    Py_XDECREF(u_arr);
    for (i = 0; i < 5; ++i) out_discard(&o[i]);
    return NULL;
}

static PyObject *ds_batch(DirectObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "batch(acc, mag)");
        return NULL;
    }
    return ds_batch_impl(self, args[0], args[1], NULL, Py_None, 0);
}

static PyObject *ds_batch_rows(DirectObject *self, PyObject *args, PyObject *kwargs) {
    static char *kw[] = {"acc", "mag", "gyr", "unusable", NULL};
    PyObject *ao, *mo, *go, *uo = Py_None;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOO|O:batch_rows", kw, &ao, &mo, &go, &uo)) return NULL;
    return ds_batch_impl(self, ao, mo, go, uo, 1);
}

static PyObject *ds_state(DirectObject *self, PyObject *unused) {
    (void)unused;
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *ds_restore(DirectObject *self, PyObject *arg) {
    if (nb_py_state_read(arg, &self->st, sizeof self->st, "DirectSurvey", 0) < 0) return NULL;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(ds_sizeof_state, nb_direct_state)

static PyObject *ds_get(DirectObject *self, void *which) {
    switch ((int)(Py_ssize_t)which) {
    case 0: return PyFloat_FromDouble(self->st.declination);
    case 1: return PyFloat_FromDouble(self->st.gravity);
    case 2: return PyFloat_FromDouble(self->st.total_ut);
    default: return PyFloat_FromDouble(self->st.dip_deg);
    }
}

static PyMethodDef ds_methods[] = {
    {"update", (PyCFunction)(void (*)(void))ds_update, METH_FASTCALL,
     "update(acc, mag) -> (inc, azi, gtf, mtf) in rad (DirectSurvey.update)"},
    {"batch", (PyCFunction)(void (*)(void))ds_batch, METH_FASTCALL,
     "batch(acc, mag) -> (inc, azi, gtf, mtf) arrays (DirectSurvey.batch)"},
    {"update_row", (PyCFunction)(void (*)(void))ds_update_row, METH_VARARGS | METH_KEYWORDS,
     "update_row(acc, mag, gyr, unusable=False) -> (inc, azi, gtf, mtf, reasons): process_direct's row"},
    {"batch_rows", (PyCFunction)(void (*)(void))ds_batch_rows, METH_VARARGS | METH_KEYWORDS,
     "batch_rows(acc, mag, gyr, unusable=None) -> (inc, azi, gtf, mtf, reasons uint8)"},
    {"state", (PyCFunction)ds_state, METH_NOARGS, "state() -> bytes of nb_direct_state"},
    {"restore", (PyCFunction)ds_restore, METH_O, "restore(bytes): set the state from state()'s bytes"},
    {"sizeof_state", ds_sizeof_state, METH_NOARGS | METH_CLASS, "sizeof(nb_direct_state) in bytes"},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef ds_getset[] = {
    {"declination", (getter)ds_get, NULL, "declination, rad", (void *)0},
    {"gravity", (getter)ds_get, NULL, "reference gravity, m/s^2", (void *)1},
    {"total_ut", (getter)ds_get, NULL, "reference total field, uT", (void *)2},
    {"dip_deg", (getter)ds_get, NULL, "reference dip, deg", (void *)3},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject DirectType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "nearbit._core._angles.DirectSurvey",
    .tp_basicsize = sizeof(DirectObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The direct method (nb_direct_*): DirectSurvey(declination_deg=0.0, gravity=9.80665, total_ut=nan, "
              "dip_deg=nan, vertical_inc_deg=1.0, along_field_deg=3.0, gravity_mg=3.0, total_field_nt=300.0, "
              "qc_dip_deg=0.45, rest_rate_rad_s=0.03)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)ds_init,
    .tp_methods = ds_methods,
    .tp_getset = ds_getset,
};

/* ------------------------------------------------------------------ module */
static PyMethodDef methods[] = {
    {"wrap_2pi", f_wrap_2pi, METH_O, "wrap_2pi(a): a in [0, 2 pi) (formulas.wrap_2pi)"},
    {"quat_multiply", (PyCFunction)(void (*)(void))f_quat_multiply, METH_FASTCALL,
     "quat_multiply(p, q) -> p (x) q (rotations.quat_multiply)"},
    {"dcm_from_quat", f_dcm_from_quat, METH_O, "dcm_from_quat(q) -> C_bn (rotations.dcm_from_quat)"},
    {"quat_from_rotvec", f_quat_from_rotvec, METH_O, "quat_from_rotvec(rv) -> q (rotations.quat_from_rotvec)"},
    {"angles_from_quat", f_angles_from_quat, METH_O,
     "angles_from_quat(q) -> (inc, azi, gtf) (rotations.angles_from_quat)"},
    {"attitude_angles", (PyCFunction)(void (*)(void))f_attitude_angles, METH_FASTCALL,
     "attitude_angles(q, field_ned_ut) -> (inc, azi, gtf, mtf): KF1's angles as PaperPipeline._finish"},
    {"toolface_offset", (PyCFunction)(void (*)(void))f_toolface_offset, METH_FASTCALL,
     "toolface_offset(inc, azi_mag, dip) -> GTF - MTF (formulas.toolface_offset)"},
    {"survey_angles", (PyCFunction)(void (*)(void))f_survey_angles, METH_FASTCALL,
     "survey_angles(g, b) -> dict (formulas.survey_angles)"},
    {"angle_sigmas", (PyCFunction)(void (*)(void))f_angle_sigmas, METH_VARARGS | METH_KEYWORDS,
     "angle_sigmas(q, p_att, field_ned_ut, eps=1e-6, tilt_floor_rad=0.0, heading_floor_rad=0.0) -> (n, 4) "
     "(kf1.angle_sigmas; eps unused)"},
    {"chol3", f_chol3, METH_O, "chol3(a) -> (l, ok): lower Cholesky factors of symmetric 3x3 matrices (l NaN where not ok)"},
    {"eigh3", f_eigh3, METH_O, "eigh3(a) -> (w, v): Jacobi eigen-decomposition of symmetric 3x3 matrices"},
    {"near_vertical", (PyCFunction)(void (*)(void))f_near_vertical, METH_FASTCALL,
     "near_vertical(inc, inc_sigma, vertical_inc_deg) -> bool (toolface.near_vertical)"},
    {"along_field", (PyCFunction)(void (*)(void))f_along_field, METH_FASTCALL,
     "along_field(inc, azi_mag, dip, along_field_deg) -> bool (toolface.along_field)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_angles",
                                       "Compiled core of nearbit's angles, their sigma, M7 and the direct method "
                                       "(see nb_angles.h).",
                                       -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__angles(void) {
    PyObject *m;
    if (nb_py_numpy(&np_empty, &np_asarray, "asarray") < 0) return NULL;
    str_float64 = PyUnicode_InternFromString("float64");
    str_bool = PyUnicode_InternFromString("bool");
    str_uint8 = PyUnicode_InternFromString("uint8");
    str_c = PyUnicode_InternFromString("C");
    if (!str_float64 || !str_bool || !str_uint8 || !str_c) return NULL;
    if (PyType_Ready(&ToolfaceType) < 0 || PyType_Ready(&DirectType) < 0) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    Py_INCREF(&ToolfaceType);
    if (PyModule_AddObject(m, "DynamicToolface", (PyObject *)&ToolfaceType) < 0) {
        Py_DECREF(&ToolfaceType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&DirectType);
    if (PyModule_AddObject(m, "DirectSurvey", (PyObject *)&DirectType) < 0) {
        Py_DECREF(&DirectType);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "NEAR_VERTICAL", NB_DIRECT_NEAR_VERTICAL) < 0 ||
        PyModule_AddIntConstant(m, "ALONG_FIELD", NB_DIRECT_ALONG_FIELD) < 0 ||
        PyModule_AddIntConstant(m, "NOT_AT_REST", NB_DIRECT_NOT_AT_REST) < 0 ||
        PyModule_AddIntConstant(m, "QC_FAIL", NB_DIRECT_QC_FAIL) < 0 ||
        PyModule_AddIntConstant(m, "UNUSABLE", NB_DIRECT_UNUSABLE) < 0 ||
        PyModule_AddObject(m, "UT_MIN_TRACE_RAD2", PyFloat_FromDouble(NB_UT_MIN_TRACE_RAD2)) < 0 ||
        PyModule_AddObject(m, "ANGLE_SIGMAS_EPS", PyFloat_FromDouble(NB_ANGLE_SIGMAS_EPS)) < 0 ||
        PyModule_AddObject(m, "ANGLE_SIN_MIN", PyFloat_FromDouble(NB_ANGLE_SIN_MIN)) < 0 ||
        PyModule_AddObject(m, "CHOL_JITTER", PyFloat_FromDouble(NB_CHOL_JITTER)) < 0 ||
        PyModule_AddObject(m, "VERTICAL_SIGMAS", PyFloat_FromDouble(NB_VERTICAL_SIGMAS)) < 0 ||
        PyModule_AddObject(m, "G_STANDARD", PyFloat_FromDouble(NB_G_STANDARD)) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
