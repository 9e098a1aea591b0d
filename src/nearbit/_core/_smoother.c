/*
 * _smoother.c: CPython binding of nb_smoother, the offline method's per-row work (C API +
 * buffer protocol, no numpy headers).
 *
 *   Pass(field_ned_ut, gravity, kf1, accel_assist)
 *       one filter pass, M2 then KF1 (nb_smoother_pass, owned by the object); kf1: an
 *       AttitudeFilterSettings, accel_assist: an AccelAssistSettings (fields read by name once).
 *     update(t, acc_c, mag_c, gyr, gap=False, reopen=False) -> (have, q (4,), P (9,), status)
 *     batch(time, acc_c, mag_c, gyr, gap, reopen, q_out, p_out, status_out, reverse=False)
 *         time (n,), acc_c/mag_c/gyr (n, 3) float64; gap/reopen (n,) 1-byte bool or None;
 *         q_out (n, 4), p_out (n, 3, 3) float64, status_out (n,) int8 (KF1's codes), every row
 *         written (NaN where no estimate). reverse: the rows run from last to first with time
 *         and gyro negated (the backward pass; gap/reopen are then the reversed stream's, given
 *         per original row), the outputs written at the original rows.
 *     state() -> bytes, restore(bytes), sizeof_state() (static)
 *   Smoother(field_ned_ut, gravity, accel_bias_ms2, dip_deg, declination_deg,
 *            vertical_inc_deg=1.0, along_field_deg=3.0, mag_misalignment_deg=0.1)
 *     update(q_f, p_f, status_f, q_b, p_b, status_b, flags=0, dead=False) -> (8 values, status)
 *     batch(q_f, p_f, status_f, q_b, p_b, status_b, flags, dead, out, status_out)
 *         q (n, 4), p (n, 3, 3) float64, status_* (n,) int8, flags (n,) uint8, dead (n,) bool
 *         (or None), out (8, n) float64: inc, azi, gtf, mtf, their sigma (deg), status_out (n,)
 *         uint32 (STATUS_NAMES bits)
 *     state() -> bytes, restore(bytes), sizeof_state() (static)
 *   fuse(q_f, p_f, q_b, p_b, q_out, p_out): fuse_two_filters over n rows
 *   STATUS_NAMES: the status bits' names (bit i: [i]).
 * The batch loops run without the GIL (the object is refused to other threads meanwhile).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nb_py.h"
#include <math.h>
#include <stddef.h>
#include <string.h>

#include "nb_smoother.h"

#ifdef NB_SINGLE
#error "the binding reads and writes float64 buffers directly: it is the double build of the core"
#endif

/* ------------------------------------------------------------------ helpers */
static int number(PyObject *v, double *out, const char *what) {
    double x;
    if (!PyNumber_Check(v) || PyUnicode_Check(v)) {
        PyErr_Format(PyExc_TypeError, "%s: expected a number, got %R", what, v);
        return -1;
    }
    x = PyFloat_AsDouble(v);
    if (x == -1.0 && PyErr_Occurred()) return -1;
    *out = x;
    return 0;
}

static int attr_number(PyObject *obj, const char *name, double *out) {
    int rc;
    PyObject *v = PyObject_GetAttrString(obj, name);
    if (v == NULL) return -1;
    rc = number(v, out, name);
    Py_DECREF(v);
    return rc;
}

/* n numbers from a sequence or buffer */
static int read_n(PyObject *obj, double *out, Py_ssize_t n, const char *what) {
    PyObject *seq = PySequence_Fast(obj, "expected a sequence of numbers");
    Py_ssize_t i;
    if (seq == NULL) return -1;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd numbers", what, n);
        return -1;
    }
    for (i = 0; i < n; ++i)
        if (number(PySequence_Fast_GET_ITEM(seq, i), &out[i], what) < 0) {
            Py_DECREF(seq);
            return -1;
        }
    Py_DECREF(seq);
    return 0;
}

typedef struct {
    Py_buffer v;
    int held;
} buf_t;

/* obj as a C-contiguous buffer of nbytes (items of itemsize); None leaves it unheld when may_none */
static int get_buf(PyObject *obj, buf_t *b, Py_ssize_t nbytes, Py_ssize_t itemsize, int writable, int may_none,
                   const char *what) {
    b->held = 0;
    if (obj == Py_None) {
        if (may_none) return 0;
        PyErr_Format(PyExc_TypeError, "%s: may not be None", what);
        return -1;
    }
    if (PyObject_GetBuffer(obj, &b->v, PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0)) < 0) return -1;
    b->held = 1;
    if (b->v.len != nbytes || b->v.itemsize != itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous buffer of %zd bytes (items of %zd)", what, nbytes,
                     itemsize);
        return -1;
    }
    return 0;
}

static void release_all(buf_t *b, int n) {
    int i;
    for (i = 0; i < n; ++i)
        if (b[i].held) PyBuffer_Release(&b[i].v);
}

/* raw state as bytes / from bytes */
static PyObject *state_restore(void *st, size_t size, PyObject *obj, const char *what) {
    if (nb_py_state_read(obj, st, size, what, 1) < 0) return NULL;
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ Pass */
#define NB_KF1_NAME(f) #f,
static const char *const kf1_names[] = {NB_KF1_SETTINGS_FIELDS(NB_KF1_NAME)};
#define NB_KF1_OFFSET(f) offsetof(nb_kf1_settings, f),
static const size_t kf1_off[] = {NB_KF1_SETTINGS_FIELDS(NB_KF1_OFFSET)};
#define N_KF1 ((int)(sizeof kf1_off / sizeof kf1_off[0]))

typedef struct {
    PyObject_HEAD
    nb_smoother_pass st;
    int busy;
    int ready;
} PassObject;

static int pass_init(PassObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"field_ned_ut", "gravity", "kf1", "accel_assist", NULL};
    static const char *const forms[] = {"gyro", "rotation", "paper", "off"};
    PyObject *o_mn, *o_kf1, *o_m2, *v;
    double mn[3], g, x;
    nb_real mn_r[3];
    nb_kf1_settings k = NB_KF1_SETTINGS_DEFAULT;
    nb_m2_settings m = NB_M2_SETTINGS_DEFAULT;
    const char *form;
    int i;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the object is running a batch in another thread");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OdOO:Pass", kwlist, &o_mn, &g, &o_kf1, &o_m2)) return -1;
    if (read_n(o_mn, mn, 3, "field_ned_ut") < 0) return -1;
    for (i = 0; i < N_KF1; ++i)
        if (attr_number(o_kf1, kf1_names[i], (double *)((char *)&k + kf1_off[i])) < 0) return -1;
    v = PyObject_GetAttrString(o_m2, "form");
    if (v == NULL) return -1;
    form = PyUnicode_Check(v) ? PyUnicode_AsUTF8(v) : NULL;
    m.form = -1;
    for (i = 0; form && i < 4; ++i)
        if (strcmp(form, forms[i]) == 0) m.form = i;
    Py_DECREF(v);
    if (m.form < 0) {
        PyErr_SetString(PyExc_ValueError, "accel_assist.form: one of 'gyro', 'rotation', 'paper', 'off'");
        return -1;
    }
    if (attr_number(o_m2, "gain", &x) < 0) return -1;
    m.gain = x;
    if (attr_number(o_m2, "paper_min_ut", &x) < 0) return -1;
    m.paper_min_ut = x;
    if (attr_number(o_m2, "gyro_step_weight", &x) < 0) return -1;
    m.gyro_step_weight = x;
    if (!nb_m2_settings_valid(&m)) {
        PyErr_SetString(PyExc_ValueError, "accelerometer assist gain must be in (0, 1]");
        return -1;
    }
    for (i = 0; i < 3; ++i) mn_r[i] = mn[i];
    nb_smoother_pass_init(&self->st, &m, &k, mn_r, g);
    self->ready = 1;
    return 0;
}

static PyObject *tuple_of(const double *x, int n) {
    PyObject *t = PyTuple_New(n), *f;
    int i;
    if (t == NULL) return NULL;
    for (i = 0; i < n; ++i) {
        if ((f = PyFloat_FromDouble(x[i])) == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

static PyObject *pass_update(PassObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"t", "acc_c", "mag_c", "gyr", "gap", "reopen", NULL};
    PyObject *o_a, *o_m, *o_g;
    double t, acc[3], mag[3], gyr[3], q[4], P[9];
    int gap = 0, reopen = 0, have;
    NB_PY_READY(self, NULL, "object");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "dOOO|pp:update", kwlist, &t, &o_a, &o_m, &o_g, &gap, &reopen))
        return NULL;
    if (read_n(o_a, acc, 3, "acc_c") < 0 || read_n(o_m, mag, 3, "mag_c") < 0 || read_n(o_g, gyr, 3, "gyr") < 0)
        return NULL;
    have = nb_smoother_pass_step(&self->st, t, acc, mag, gyr, gap, reopen, q, P);
    return Py_BuildValue("(NNNi)", PyBool_FromLong(have), tuple_of(q, 4), tuple_of(P, 9),
                         nb_kf1_status(&self->st.kf1));
}

static PyObject *pass_batch(PassObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"time", "acc_c", "mag_c", "gyr", "gap", "reopen", "q_out", "p_out", "status_out",
                             "reverse", NULL};
    enum { T, A, M, G, GAP, RO, QO, PO, SO, NB };
    PyObject *o[NB];
    buf_t b[NB];
    int reverse = 0, ok = 0;
    Py_ssize_t n;
    NB_PY_READY(self, NULL, "object");
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOOO|p:batch", kwlist, &o[T], &o[A], &o[M], &o[G], &o[GAP],
                                     &o[RO], &o[QO], &o[PO], &o[SO], &reverse))
        return NULL;
    if (PyObject_GetBuffer(o[T], &b[T].v, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    b[T].held = 1;
    if (b[T].v.itemsize != 8) {
        PyErr_SetString(PyExc_ValueError, "time: expected C-contiguous float64");
        goto done;
    }
    n = b[T].v.len / 8;
    if (get_buf(o[A], &b[A], n * 24, 8, 0, 0, "acc_c") < 0 || get_buf(o[M], &b[M], n * 24, 8, 0, 0, "mag_c") < 0 ||
        get_buf(o[G], &b[G], n * 24, 8, 0, 0, "gyr") < 0 || get_buf(o[GAP], &b[GAP], n, 1, 0, 1, "gap") < 0 ||
        get_buf(o[RO], &b[RO], n, 1, 0, 1, "reopen") < 0 || get_buf(o[QO], &b[QO], n * 32, 8, 1, 0, "q_out") < 0 ||
        get_buf(o[PO], &b[PO], n * 72, 8, 1, 0, "p_out") < 0 || get_buf(o[SO], &b[SO], n, 1, 1, 0, "status_out") < 0)
        goto done;
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    {
        const double *tm = (const double *)b[T].v.buf, *ac = (const double *)b[A].v.buf;
        const double *mg = (const double *)b[M].v.buf, *gy = (const double *)b[G].v.buf;
        const unsigned char *gp = b[GAP].held ? (const unsigned char *)b[GAP].v.buf : NULL;
        const unsigned char *ro = b[RO].held ? (const unsigned char *)b[RO].v.buf : NULL;
        double *qo = (double *)b[QO].v.buf, *po = (double *)b[PO].v.buf;
        signed char *so = (signed char *)b[SO].v.buf;
        Py_ssize_t i, k;
        for (i = 0; i < n; ++i) {
            k = reverse ? n - 1 - i : i;
            if (reverse) {
                const double w[3] = {-gy[3 * k], -gy[3 * k + 1], -gy[3 * k + 2]};
                nb_smoother_pass_step(&self->st, -tm[k], ac + 3 * k, mg + 3 * k, w, gp ? gp[k] != 0 : 0,
                                      ro ? ro[k] != 0 : 0, qo + 4 * k, po + 9 * k);
            } else {
                nb_smoother_pass_step(&self->st, tm[k], ac + 3 * k, mg + 3 * k, gy + 3 * k, gp ? gp[k] != 0 : 0,
                                      ro ? ro[k] != 0 : 0, qo + 4 * k, po + 9 * k);
            }
            so[k] = (signed char)nb_kf1_status(&self->st.kf1);
        }
    }
    Py_END_ALLOW_THREADS
    self->busy = 0;
    ok = 1;
done:
    release_all(b, NB);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

static PyObject *pass_state(PassObject *self, PyObject *unused) {
    (void)unused;
    NB_PY_READY(self, NULL, "object");
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *pass_restore(PassObject *self, PyObject *obj) {
    NB_PY_READY(self, NULL, "object");
    return state_restore(&self->st, sizeof self->st, obj, "Pass");
}

NB_PY_SIZEOF(pass_sizeof_state, nb_smoother_pass)

static PyMethodDef pass_methods[] = {
    {"update", (PyCFunction)(void (*)(void))pass_update, METH_VARARGS | METH_KEYWORDS,
     "update(t, acc_c, mag_c, gyr, gap=False, reopen=False) -> (have, q, P, status): one row, M2 then KF1"},
    {"batch", (PyCFunction)(void (*)(void))pass_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(time, acc_c, mag_c, gyr, gap, reopen, q_out, p_out, status_out, reverse=False)"},
    {"state", (PyCFunction)pass_state, METH_NOARGS, "state() -> bytes: the raw nb_smoother_pass"},
    {"restore", (PyCFunction)pass_restore, METH_O, "restore(bytes): set the raw nb_smoother_pass"},
    {"sizeof_state", (PyCFunction)pass_sizeof_state, METH_NOARGS | METH_STATIC, "bytes of nb_smoother_pass"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject PassType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._smoother.Pass",
    .tp_basicsize = sizeof(PassObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "One pass of the offline smoother in C, M2 then KF1 (nb_smoother_pass): "
              "Pass(field_ned_ut, gravity, kf1, accel_assist)",
    .tp_methods = pass_methods,
    .tp_init = (initproc)pass_init,
    .tp_new = PyType_GenericNew,
};

/* ------------------------------------------------------------------ Smoother */
typedef struct {
    PyObject_HEAD
    nb_smoother_state st;
    int busy;
    int ready;
} SmootherObject;

static int smoother_init(SmootherObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"field_ned_ut", "gravity", "accel_bias_ms2", "dip_deg", "declination_deg",
                             "vertical_inc_deg", "along_field_deg", "mag_misalignment_deg", NULL};
    nb_smoother_settings s = NB_SMOOTHER_SETTINGS_DEFAULT;
    PyObject *o_mn;
    double v = 1.0, a = 3.0;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the object is running a batch in another thread");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "Odddd|ddd:Smoother", kwlist, &o_mn, &s.gravity, &s.accel_bias_ms2,
                                     &s.dip_deg, &s.declination_deg, &v, &a, &s.mag_misalignment_deg))
        return -1;
    if (read_n(o_mn, s.field_ned_ut, 3, "field_ned_ut") < 0) return -1;
    s.toolface.vertical_inc_deg = v;
    s.toolface.along_field_deg = a;
    nb_smoother_init(&self->st, &s);
    self->ready = 1;
    return 0;
}

static PyObject *smoother_update(SmootherObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"q_f", "p_f", "status_f", "q_b", "p_b", "status_b", "flags", "dead", NULL};
    PyObject *oqf, *opf, *oqb, *opb;
    double qf[4], pf[9], qb[4], pb[9], out[8];
    int sf, sb, dead = 0;
    unsigned int flags = 0;
    uint32_t status;
    NB_PY_READY(self, NULL, "object");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOiOOi|Ip:update", kwlist, &oqf, &opf, &sf, &oqb, &opb, &sb,
                                     &flags, &dead))
        return NULL;
    if (read_n(oqf, qf, 4, "q_f") < 0 || read_n(opf, pf, 9, "p_f") < 0 || read_n(oqb, qb, 4, "q_b") < 0 ||
        read_n(opb, pb, 9, "p_b") < 0)
        return NULL;
    status = nb_smoother_row(&self->st, qf, pf, sf, qb, pb, sb, flags, dead, out, NULL, NULL);
    return Py_BuildValue("(Nk)", tuple_of(out, 8), (unsigned long)status);
}

static PyObject *smoother_batch(SmootherObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"q_f", "p_f", "status_f", "q_b", "p_b", "status_b", "flags", "dead", "out",
                             "status_out", NULL};
    enum { QF, PF, SF, QB, PB, SB, FL, DE, OUT, SO, NB };
    PyObject *o[NB];
    buf_t b[NB];
    int ok = 0;
    Py_ssize_t n;
    NB_PY_READY(self, NULL, "object");
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOOOO:batch", kwlist, &o[QF], &o[PF], &o[SF], &o[QB],
                                     &o[PB], &o[SB], &o[FL], &o[DE], &o[OUT], &o[SO]))
        return NULL;
    if (PyObject_GetBuffer(o[SF], &b[SF].v, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    b[SF].held = 1;
    if (b[SF].v.itemsize != 1) {
        PyErr_SetString(PyExc_ValueError, "status_f: expected C-contiguous int8");
        goto done;
    }
    n = b[SF].v.len;
    if (get_buf(o[QF], &b[QF], n * 32, 8, 0, 0, "q_f") < 0 || get_buf(o[PF], &b[PF], n * 72, 8, 0, 0, "p_f") < 0 ||
        get_buf(o[QB], &b[QB], n * 32, 8, 0, 0, "q_b") < 0 || get_buf(o[PB], &b[PB], n * 72, 8, 0, 0, "p_b") < 0 ||
        get_buf(o[SB], &b[SB], n, 1, 0, 0, "status_b") < 0 || get_buf(o[FL], &b[FL], n, 1, 0, 1, "flags") < 0 ||
        get_buf(o[DE], &b[DE], n, 1, 0, 1, "dead") < 0 || get_buf(o[OUT], &b[OUT], n * 64, 8, 1, 0, "out") < 0 ||
        get_buf(o[SO], &b[SO], n * 4, 4, 1, 0, "status_out") < 0)
        goto done;
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    {
        const double *qf = (const double *)b[QF].v.buf, *pf = (const double *)b[PF].v.buf;
        const double *qb = (const double *)b[QB].v.buf, *pb = (const double *)b[PB].v.buf;
        const signed char *sf = (const signed char *)b[SF].v.buf, *sb = (const signed char *)b[SB].v.buf;
        const unsigned char *fl = b[FL].held ? (const unsigned char *)b[FL].v.buf : NULL;
        const unsigned char *de = b[DE].held ? (const unsigned char *)b[DE].v.buf : NULL;
        double *out = (double *)b[OUT].v.buf;
        uint32_t *so = (uint32_t *)b[SO].v.buf;
        Py_ssize_t k;
        int i;
        for (k = 0; k < n; ++k) {
            double r[8];
            so[k] = nb_smoother_row(&self->st, qf + 4 * k, pf + 9 * k, sf[k], qb + 4 * k, pb + 9 * k, sb[k],
                                    fl ? fl[k] : 0u, de ? de[k] != 0 : 0, r, NULL, NULL);
            for (i = 0; i < 8; ++i) out[(Py_ssize_t)i * n + k] = r[i];
        }
    }
    Py_END_ALLOW_THREADS
    self->busy = 0;
    ok = 1;
done:
    release_all(b, NB);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

static PyObject *smoother_state(SmootherObject *self, PyObject *unused) {
    (void)unused;
    NB_PY_READY(self, NULL, "object");
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *smoother_restore(SmootherObject *self, PyObject *obj) {
    NB_PY_READY(self, NULL, "object");
    return state_restore(&self->st, sizeof self->st, obj, "Smoother");
}

NB_PY_SIZEOF(smoother_sizeof_state, nb_smoother_state)

static PyMethodDef smoother_methods[] = {
    {"update", (PyCFunction)(void (*)(void))smoother_update, METH_VARARGS | METH_KEYWORDS,
     "update(q_f, p_f, status_f, q_b, p_b, status_b, flags=0, dead=False) -> (8 values, status): one fused row"},
    {"batch", (PyCFunction)(void (*)(void))smoother_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(q_f, p_f, status_f, q_b, p_b, status_b, flags, dead, out (8, n), status_out (n,) uint32)"},
    {"state", (PyCFunction)smoother_state, METH_NOARGS, "state() -> bytes: the raw nb_smoother_state"},
    {"restore", (PyCFunction)smoother_restore, METH_O, "restore(bytes): set the raw nb_smoother_state"},
    {"sizeof_state", (PyCFunction)smoother_sizeof_state, METH_NOARGS | METH_STATIC, "bytes of nb_smoother_state"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject SmootherType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._smoother.Smoother",
    .tp_basicsize = sizeof(SmootherObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "The offline smoother's fused rows in C (nb_smoother_row): Smoother(field_ned_ut, gravity, "
              "accel_bias_ms2, dip_deg, declination_deg, vertical_inc_deg=1.0, along_field_deg=3.0, mag_misalignment_deg=0.1)",
    .tp_methods = smoother_methods,
    .tp_init = (initproc)smoother_init,
    .tp_new = PyType_GenericNew,
};

/* ------------------------------------------------------------------ module */
static PyObject *mod_fuse(PyObject *m, PyObject *args) {
    enum { QF, PF, QB, PB, QO, PO, NB };
    PyObject *o[NB];
    buf_t b[NB];
    Py_ssize_t n;
    int ok = 0;
    (void)m;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "OOOOOO:fuse", &o[QF], &o[PF], &o[QB], &o[PB], &o[QO], &o[PO])) return NULL;
    if (PyObject_GetBuffer(o[QF], &b[QF].v, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    b[QF].held = 1;
    if (b[QF].v.itemsize != 8 || b[QF].v.len % 32) {
        PyErr_SetString(PyExc_ValueError, "q_f: expected C-contiguous float64 (n, 4)");
        goto done;
    }
    n = b[QF].v.len / 32;
    if (get_buf(o[PF], &b[PF], n * 72, 8, 0, 0, "p_f") < 0 || get_buf(o[QB], &b[QB], n * 32, 8, 0, 0, "q_b") < 0 ||
        get_buf(o[PB], &b[PB], n * 72, 8, 0, 0, "p_b") < 0 || get_buf(o[QO], &b[QO], n * 32, 8, 1, 0, "q_out") < 0 ||
        get_buf(o[PO], &b[PO], n * 72, 8, 1, 0, "p_out") < 0)
        goto done;
    Py_BEGIN_ALLOW_THREADS
    {
        const double *qf = (const double *)b[QF].v.buf, *pf = (const double *)b[PF].v.buf;
        const double *qb = (const double *)b[QB].v.buf, *pb = (const double *)b[PB].v.buf;
        double *qo = (double *)b[QO].v.buf, *po = (double *)b[PO].v.buf;
        Py_ssize_t k;
        for (k = 0; k < n; ++k) nb_smoother_fuse(qf + 4 * k, pf + 9 * k, qb + 4 * k, pb + 9 * k, qo + 4 * k, po + 9 * k);
    }
    Py_END_ALLOW_THREADS
    ok = 1;
done:
    release_all(b, NB);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef module_methods[] = {
    {"fuse", mod_fuse, METH_VARARGS, "fuse(q_f, p_f, q_b, p_b, q_out, p_out): fuse_two_filters over n rows"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_smoother",
                                       "The offline smoother's passes and fused rows in C (nb_smoother)", -1,
                                       module_methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__smoother(void) {
    PyObject *m, *names;
    int i;
    if (PyType_Ready(&PassType) < 0 || PyType_Ready(&SmootherType) < 0) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    names = PyTuple_New(NB_SM_NSTATUS);
    if (names == NULL) return NULL;
    for (i = 0; i < NB_SM_NSTATUS; ++i) PyTuple_SET_ITEM(names, i, PyUnicode_FromString(nb_smoother_status_name(i)));
    Py_INCREF(&PassType);
    Py_INCREF(&SmootherType);
    if (PyModule_AddObject(m, "Pass", (PyObject *)&PassType) < 0 ||
        PyModule_AddObject(m, "Smoother", (PyObject *)&SmootherType) < 0 ||
        PyModule_AddObject(m, "STATUS_NAMES", names) < 0)
        return NULL;
    return m;
}
