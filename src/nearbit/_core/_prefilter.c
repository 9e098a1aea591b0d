/*
 * _prefilter.c: CPython binding of the pre-filter cores nb_m3 (M3, rotation compensation),
 * nb_m2 (M2, fluxgate-assisted accelerometers) and nb_kf2 (KF2, depth filter); C API + buffer
 * protocol, no numpy headers (numpy.asarray / numpy.empty are looked up at module init).
 *
 * Three extension types own their C state (the nb_*_state struct lives inside the Python
 * object; nothing is copied to or from Python attributes):
 *
 *   RotationCompensator(settings=None, *, offset_m=(0, 0), rate_tracker_tc_s=0.05)
 *       update(acc, gyr, dt) -> ndarray (3,);  batch(acc, gyr, time) -> ndarray (n, 3)
 *   FluxgateAssistedAccel(settings=None, *, form='rotation', gain=0.2, paper_min_ut=2.0,
 *                         gyro_step_weight=0.5)
 *       update(acc, mag, gyr=None, dt=0.0) -> ndarray (3,)
 *       batch(acc, mag, gyr=None, time=None) -> ndarray (n, 3);  reset()
 *   DepthFilter(settings=None, *, accel_sigma_ms2=None, jerk_sigma=1e-6, max_rop_m_per_h=400,
 *               rop_walk_m_per_h_per_sqrt_s=2, start_md_m=0, accel_decay_s=10, rop_window_s=10)
 *       update(dt, a_axial, accel_var, md_known=nan, at_rest=False) -> (md, rop)
 *       batch(time, a_axial, accel_var, md_known=None, at_rest=None) -> (md, rop) ndarrays
 *
 * settings: optionally the Python stage's settings dataclass (any object with the same
 * attribute names); keywords override it. Every type also has state() -> bytes (the raw
 * struct, settings included), restore(bytes), sizeof_state() (static), and the attributes
 * t_last (alias _t_last, writable: the per-sample path sets it so a later batch continues, as
 * PaperPipeline.update does) plus read-only views of the state. Batch inputs are any
 * array-like (numpy.asarray(x, float64, order='C')); the batch loops run without the GIL (an
 * object is refused to other threads meanwhile).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nb_py.h"
#include <math.h>
#include <string.h>

#include "nb_kf2.h"
#include "nb_m2.h"
#include "nb_m3.h"

/* the binding moves float64 buffers straight into the core: the core must be the double build */
typedef char nb_real_is_double[(sizeof(nb_real) == sizeof(double)) ? 1 : -1];

static PyObject *np_asarray, *np_empty, *kw_float64, *kw_bool;
static const char *form_names[4] = {"gyro", "rotation", "paper", "off"};

/* ------------------------------------------------------------------ buffers */
typedef struct {
    PyObject *arr;
    Py_buffer v;
    int held;
} buf_t;

static void buf_release(buf_t *b) {
    if (b->held) PyBuffer_Release(&b->v);
    b->held = 0;
    Py_CLEAR(b->arr);
}

/* obj as a C-contiguous float64 (or bool) array; the array and its buffer are held in b */
static int buf_in(PyObject *obj, int as_bool, buf_t *b, const char *what) {
    PyObject *args;
    b->arr = NULL;
    b->held = 0;
    args = PyTuple_Pack(1, obj);
    if (args == NULL) return -1;
    b->arr = PyObject_Call(np_asarray, args, as_bool ? kw_bool : kw_float64);
    Py_DECREF(args);
    if (b->arr == NULL) {
        if (PyErr_ExceptionMatches(PyExc_TypeError) || PyErr_ExceptionMatches(PyExc_ValueError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "%s: not an array of numbers", what);
        }
        return -1;
    }
    if (PyObject_GetBuffer(b->arr, &b->v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        Py_CLEAR(b->arr);
        return -1;
    }
    b->held = 1;
    if (!(as_bool ? nb_py_is_native(&b->v, '?', 1) : nb_py_is_native(&b->v, 'd', 8))) {
        PyErr_Format(PyExc_ValueError, "%s: expected %s values", what, as_bool ? "bool" : "float64");
        buf_release(b);
        return -1;
    }
    return 0;
}

/* b has shape (n,) (cols 0) or (n, cols); an empty input is accepted for n = 0 */
static int buf_shape(buf_t *b, Py_ssize_t n, int cols, const char *what) {
    const Py_buffer *v = &b->v;
    int ok;
    if (n == 0 && v->len == 0) return 0;
    if (cols == 0)
        ok = v->ndim == 1 && v->shape[0] == n;
    else
        ok = v->ndim == 2 && v->shape[0] == n && v->shape[1] == cols;
    if (ok) return 0;
    if (cols == 0)
        PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd,)", what, n);
    else
        PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd, %d)", what, n, cols);
    return -1;
}

static int buf_rows(PyObject *obj, int as_bool, buf_t *b, Py_ssize_t n, int cols, const char *what) {
    if (buf_in(obj, as_bool, b, what) < 0) return -1;
    if (buf_shape(b, n, cols, what) < 0) {
        buf_release(b);
        return -1;
    }
    return 0;
}

/* a new float64 array of shape (n,) (cols 0) or (n, cols), writable buffer held in b */
static int buf_out(buf_t *b, Py_ssize_t n, int cols) {
    PyObject *shape = cols ? Py_BuildValue("((nn))", n, (Py_ssize_t)cols) : Py_BuildValue("((n))", n);
    b->arr = NULL;
    b->held = 0;
    if (shape == NULL) return -1;
    b->arr = PyObject_Call(np_empty, shape, NULL);
    Py_DECREF(shape);
    if (b->arr == NULL) return -1;
    if (PyObject_GetBuffer(b->arr, &b->v, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) {
        Py_CLEAR(b->arr);
        return -1;
    }
    b->held = 1;
    return 0;
}

/* three doubles out of obj (a C-contiguous float64 buffer directly, else numpy.asarray) */
static int read3(PyObject *obj, double out[3], const char *what) {
    Py_buffer v;
    buf_t b;
    if (PyObject_GetBuffer(obj, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        if (nb_py_is_native(&v, 'd', 8) && v.len == 24) {
            memcpy(out, v.buf, 24);
            PyBuffer_Release(&v);
            return 0;
        }
        PyBuffer_Release(&v);
    } else {
        PyErr_Clear();
    }
    if (buf_in(obj, 0, &b, what) < 0) return -1;
    if (b.v.len != 24) {
        buf_release(&b);
        PyErr_Format(PyExc_ValueError, "%s: expected 3 values", what);
        return -1;
    }
    memcpy(out, b.v.buf, 24);
    buf_release(&b);
    return 0;
}

static PyObject *vec3(const double x[3]) {
    buf_t b;
    if (buf_out(&b, 3, 0) < 0) return NULL;
    memcpy(b.v.buf, x, 24);
    PyBuffer_Release(&b.v);
    return b.arr;
}

static int to_double(PyObject *obj, double *out, const char *what) {
    double x = PyFloat_AsDouble(obj);
    if (x == -1.0 && PyErr_Occurred()) {
        if (PyErr_ExceptionMatches(PyExc_TypeError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "%s: expected a number", what);
        }
        return -1;
    }
    *out = x;
    return 0;
}

/* a setting: the keyword if given, else the settings object's attribute. Returns a new
 * reference, or NULL for "neither" (keep the default; *err 0) or an error (*err 1). */
static PyObject *setting(PyObject *kwargs, PyObject *settings, const char *name, int *err) {
    PyObject *v;
    *err = 0;
    if (kwargs) {
        v = PyDict_GetItemString(kwargs, name);
        if (v) {
            Py_INCREF(v);
            return v;
        }
    }
    if (settings && settings != Py_None) {
        v = PyObject_GetAttrString(settings, name);
        if (v) return v;
        if (!PyErr_ExceptionMatches(PyExc_AttributeError)) {
            *err = 1;
            return NULL;
        }
        PyErr_Clear();
    }
    return NULL;
}

static int setting_double(PyObject *kwargs, PyObject *settings, const char *name, double *out) {
    int err;
    PyObject *v = setting(kwargs, settings, name, &err);
    int rc;
    if (err) return -1;
    if (v == NULL) return 0; /* keep the default */
    rc = to_double(v, out, name);
    Py_DECREF(v);
    return rc;
}

/* refuse unknown keywords (names: NULL-terminated) */
static int check_keywords(PyObject *kwargs, const char *const *names, const char *type) {
    PyObject *key, *value;
    Py_ssize_t pos = 0;
    if (kwargs == NULL) return 0;
    while (PyDict_Next(kwargs, &pos, &key, &value)) {
        const char *const *n;
        const char *k = PyUnicode_Check(key) ? PyUnicode_AsUTF8(key) : NULL;
        int known = 0;
        if (k == NULL) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "%s: keywords must be strings", type);
            return -1;
        }
        for (n = names; *n; ++n)
            if (strcmp(*n, k) == 0) known = 1;
        if (!known) {
            PyErr_Format(PyExc_TypeError, "%s: unexpected keyword argument '%s'", type, k);
            return -1;
        }
    }
    return 0;
}

static int settings_arg(PyObject *args, PyObject **settings, const char *type) {
    Py_ssize_t n = PyTuple_GET_SIZE(args);
    *settings = NULL;
    if (n > 1) {
        PyErr_Format(PyExc_TypeError, "%s takes at most one positional argument (the settings)", type);
        return -1;
    }
    if (n == 1) *settings = PyTuple_GET_ITEM(args, 0);
    return 0;
}

static int set_time(nb_time *t, PyObject *value) {
    double x;
    if (value == NULL) {
        PyErr_SetString(PyExc_AttributeError, "t_last cannot be deleted");
        return -1;
    }
    if (to_double(value, &x, "t_last") < 0) return -1;
    *t = x;
    return 0;
}

/* ================================================================== M3 */
typedef struct {
    PyObject_HEAD
    nb_m3_state st;
    int busy;
} M3Object;

static PyObject *m3_new(PyTypeObject *type, PyObject *args, PyObject *kwargs) {
    M3Object *self = (M3Object *)type->tp_alloc(type, 0);
    (void)args;
    (void)kwargs;
    if (self) nb_m3_init(&self->st, NULL);
    return (PyObject *)self;
}

static int m3_init(M3Object *self, PyObject *args, PyObject *kwargs) {
    static const char *const names[] = {"offset_m", "rate_tracker_tc_s", NULL};
    nb_m3_settings s = NB_M3_SETTINGS_DEFAULT;
    PyObject *settings, *off, *seq;
    int err;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the filter is running a batch in another thread");
        return -1;
    }
    if (settings_arg(args, &settings, "RotationCompensator") < 0 ||
        check_keywords(kwargs, names, "RotationCompensator") < 0)
        return -1;
    if (setting_double(kwargs, settings, "rate_tracker_tc_s", &s.rate_tracker_tc_s) < 0) return -1;
    off = setting(kwargs, settings, "offset_m", &err);
    if (err) return -1;
    if (off) {
        seq = PySequence_Fast(off, "offset_m: expected (rx, ry)");
        Py_DECREF(off);
        if (seq == NULL) return -1;
        if (PySequence_Fast_GET_SIZE(seq) != 2) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "offset_m: expected (rx, ry)");
            return -1;
        }
        if (to_double(PySequence_Fast_GET_ITEM(seq, 0), &s.offset_m[0], "offset_m") < 0 ||
            to_double(PySequence_Fast_GET_ITEM(seq, 1), &s.offset_m[1], "offset_m") < 0) {
            Py_DECREF(seq);
            return -1;
        }
        Py_DECREF(seq);
    }
    nb_m3_init(&self->st, &s);
    return 0;
}

static PyObject *m3_update(M3Object *self, PyObject *args) {
    PyObject *a, *g, *d;
    double acc[3], gyr[3], dt, out[3];
    NB_PY_BUSY(self, NULL, "filter");
    if (!PyArg_UnpackTuple(args, "update", 3, 3, &a, &g, &d)) return NULL;
    if (read3(a, acc, "acc") < 0 || read3(g, gyr, "gyr") < 0 || to_double(d, &dt, "dt") < 0) return NULL;
    nb_m3_step(&self->st, acc, gyr, dt, out);
    return vec3(out);
}

static PyObject *m3_batch(M3Object *self, PyObject *args) {
    PyObject *a, *g, *t;
    buf_t bt, ba, bg, bo;
    Py_ssize_t n;
    NB_PY_BUSY(self, NULL, "filter");
    if (!PyArg_UnpackTuple(args, "batch", 3, 3, &a, &g, &t)) return NULL;
    if (buf_in(t, 0, &bt, "time") < 0) return NULL;
    if (bt.v.ndim != 1) {
        buf_release(&bt);
        PyErr_SetString(PyExc_ValueError, "time: expected a 1-D array");
        return NULL;
    }
    n = bt.v.shape[0];
    if (buf_rows(a, 0, &ba, n, 3, "acc") < 0) {
        buf_release(&bt);
        return NULL;
    }
    if (buf_rows(g, 0, &bg, n, 3, "gyr") < 0 || buf_out(&bo, n, 3) < 0) {
        if (bg.held) buf_release(&bg);
        buf_release(&ba);
        buf_release(&bt);
        return NULL;
    }
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    nb_m3_batch(&self->st, (long)n, (const nb_stamp *)bt.v.buf, (const nb_real *)ba.v.buf, (const nb_real *)bg.v.buf,
                (nb_real *)bo.v.buf);
    Py_END_ALLOW_THREADS
    self->busy = 0;
    buf_release(&bt);
    buf_release(&ba);
    buf_release(&bg);
    PyBuffer_Release(&bo.v);
    return bo.arr;
}

static PyObject *m3_state(M3Object *self, PyObject *unused) {
    (void)unused;
    NB_PY_BUSY(self, NULL, "filter");
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *m3_restore(M3Object *self, PyObject *obj) {
    NB_PY_BUSY(self, NULL, "filter");
    if (nb_py_state_read(obj, &self->st, sizeof self->st, "RotationCompensator", 1) < 0) return NULL;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(m3_sizeof_state, nb_m3_state)

static PyObject *m3_get_active(M3Object *self, void *c) {
    (void)c;
    return PyBool_FromLong(nb_m3_active(&self->st));
}
static PyObject *m3_get_omega(M3Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.omega);
}
static PyObject *m3_get_omega_dot(M3Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.omega_dot);
}
static PyObject *m3_get_rx(M3Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.s.offset_m[0]);
}
static PyObject *m3_get_ry(M3Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.s.offset_m[1]);
}
static PyObject *m3_get_offset(M3Object *self, void *c) {
    (void)c;
    return Py_BuildValue("(dd)", self->st.s.offset_m[0], self->st.s.offset_m[1]);
}
static PyObject *m3_get_tc(M3Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.s.rate_tracker_tc_s);
}
static PyObject *m3_get_t_last(M3Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.t_last);
}
static int m3_set_t_last(M3Object *self, PyObject *v, void *c) {
    (void)c;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the filter is running a batch in another thread");
        return -1;
    }
    return set_time(&self->st.t_last, v);
}

static PyMethodDef m3_methods[] = {
    {"update", (PyCFunction)m3_update, METH_VARARGS,
     "update(acc, gyr, dt) -> ndarray (3,): one sample (RotationCompensator.update)."},
    {"batch", (PyCFunction)m3_batch, METH_VARARGS,
     "batch(acc, gyr, time) -> ndarray (n, 3) (RotationCompensator.batch; continues from t_last)."},
    {"state", (PyCFunction)m3_state, METH_NOARGS, "state() -> bytes: the raw nb_m3_state."},
    {"restore", (PyCFunction)m3_restore, METH_O, "restore(bytes): set the raw nb_m3_state."},
    {"sizeof_state", (PyCFunction)m3_sizeof_state, METH_NOARGS | METH_STATIC, "sizeof(nb_m3_state) in bytes."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef m3_getset[] = {
    {"active", (getter)m3_get_active, NULL, "the offset is not zero", NULL},
    {"omega", (getter)m3_get_omega, NULL, "tracked w_z, rad/s (NaN before the first gyro)", NULL},
    {"omega_dot", (getter)m3_get_omega_dot, NULL, "tracked dw_z/dt, rad/s^2", NULL},
    {"rx", (getter)m3_get_rx, NULL, "radial offset x, m", NULL},
    {"ry", (getter)m3_get_ry, NULL, "radial offset y, m", NULL},
    {"offset_m", (getter)m3_get_offset, NULL, "(rx, ry), m", NULL},
    {"rate_tracker_tc_s", (getter)m3_get_tc, NULL, "tracker time constant, s", NULL},
    {"t_last", (getter)m3_get_t_last, (setter)m3_set_t_last, "time of the last sample of the previous batch", NULL},
    {"_t_last", (getter)m3_get_t_last, (setter)m3_set_t_last, "alias of t_last (the Python class's name)", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject M3Type = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._prefilter.RotationCompensator",
    .tp_basicsize = sizeof(M3Object),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "M3 rotation compensation in C (nb_m3): RotationCompensator(settings=None, *, offset_m=(0, 0), "
              "rate_tracker_tc_s=0.05).",
    .tp_methods = m3_methods,
    .tp_getset = m3_getset,
    .tp_init = (initproc)m3_init,
    .tp_new = m3_new,
};

/* ================================================================== M2 */
typedef struct {
    PyObject_HEAD
    nb_m2_state st;
    int busy;
} M2Object;

static PyObject *m2_new(PyTypeObject *type, PyObject *args, PyObject *kwargs) {
    M2Object *self = (M2Object *)type->tp_alloc(type, 0);
    (void)args;
    (void)kwargs;
    if (self) nb_m2_init(&self->st, NULL);
    return (PyObject *)self;
}

static int m2_init(M2Object *self, PyObject *args, PyObject *kwargs) {
    static const char *const names[] = {"form", "gain", "paper_min_ut", "gyro_step_weight", NULL};
    nb_m2_settings s = NB_M2_SETTINGS_DEFAULT;
    PyObject *settings, *form;
    int err, i;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the filter is running a batch in another thread");
        return -1;
    }
    if (settings_arg(args, &settings, "FluxgateAssistedAccel") < 0 ||
        check_keywords(kwargs, names, "FluxgateAssistedAccel") < 0)
        return -1;
    if (setting_double(kwargs, settings, "gain", &s.gain) < 0 ||
        setting_double(kwargs, settings, "paper_min_ut", &s.paper_min_ut) < 0 ||
        setting_double(kwargs, settings, "gyro_step_weight", &s.gyro_step_weight) < 0)
        return -1;
    form = setting(kwargs, settings, "form", &err);
    if (err) return -1;
    if (form) {
        s.form = -1;
        if (PyUnicode_Check(form))
            for (i = 0; i < 4; ++i)
                if (PyUnicode_CompareWithASCIIString(form, form_names[i]) == 0) s.form = i;
        if (s.form < 0) {
            PyErr_Format(PyExc_ValueError, "accelerometer assist form must be gyro, rotation, paper or off, not %R",
                         form);
            Py_DECREF(form);
            return -1;
        }
        Py_DECREF(form);
    }
    if (!(s.gain > 0.0 && s.gain <= 1.0)) {
        PyErr_SetString(PyExc_ValueError, "accelerometer assist gain must be in (0, 1]");
        return -1;
    }
    if (!(s.gyro_step_weight >= 0.0 && s.gyro_step_weight <= 1.0)) {
        PyErr_SetString(PyExc_ValueError, "accelerometer assist gyro_step_weight must be in [0, 1]");
        return -1;
    }
    nb_m2_init(&self->st, &s);
    return 0;
}

static PyObject *m2_update(M2Object *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"acc", "mag", "gyr", "dt", NULL};
    PyObject *a, *m, *g = Py_None, *d = NULL;
    double acc[3], mag[3], gyr[3], dt = 0.0, out[3];
    NB_PY_BUSY(self, NULL, "filter");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OO|OO:update", kwlist, &a, &m, &g, &d)) return NULL;
    if (read3(a, acc, "acc") < 0 || read3(m, mag, "mag") < 0) return NULL;
    if (g != Py_None && read3(g, gyr, "gyr") < 0) return NULL;
    if (d != NULL && to_double(d, &dt, "dt") < 0) return NULL;
    nb_m2_step(&self->st, acc, mag, g == Py_None ? NULL : gyr, dt, out);
    return vec3(out);
}

static PyObject *m2_batch(M2Object *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"acc", "mag", "gyr", "time", NULL};
    PyObject *a, *m, *g = Py_None, *t = Py_None;
    buf_t ba, bm, bg, bt, bo;
    Py_ssize_t n;
    int rc;
    NB_PY_BUSY(self, NULL, "filter");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OO|OO:batch", kwlist, &a, &m, &g, &t)) return NULL;
    if (self->st.s.form == NB_M2_GYRO && (g == Py_None || t == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "accelerometer assist form 'gyro' needs the gyro and the time");
        return NULL;
    }
    if (g != Py_None && t == Py_None) {
        PyErr_SetString(PyExc_ValueError, "accelerometer assist batch: the gyro needs the time");
        return NULL;
    }
    bg.held = bt.held = 0;
    bg.arr = bt.arr = NULL;
    if (buf_in(a, 0, &ba, "acc") < 0) return NULL;
    n = ba.v.ndim >= 1 ? ba.v.shape[0] : -1;
    if (n < 0 || buf_shape(&ba, n, 3, "acc") < 0) {
        if (n < 0) PyErr_SetString(PyExc_ValueError, "acc: expected shape (n, 3)");
        buf_release(&ba);
        return NULL;
    }
    if (buf_rows(m, 0, &bm, n, 3, "mag") < 0) {
        buf_release(&ba);
        return NULL;
    }
    if ((g != Py_None && (buf_rows(g, 0, &bg, n, 3, "gyr") < 0 || buf_rows(t, 0, &bt, n, 0, "time") < 0)) ||
        buf_out(&bo, n, 3) < 0) {
        buf_release(&bt);
        buf_release(&bg);
        buf_release(&bm);
        buf_release(&ba);
        return NULL;
    }
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    rc = nb_m2_batch(&self->st, (long)n, (const nb_real *)ba.v.buf, (const nb_real *)bm.v.buf,
                     bg.held ? (const nb_real *)bg.v.buf : NULL, bt.held ? (const nb_stamp *)bt.v.buf : NULL,
                     (nb_real *)bo.v.buf);
    Py_END_ALLOW_THREADS
    self->busy = 0;
    buf_release(&bt);
    buf_release(&bg);
    buf_release(&bm);
    buf_release(&ba);
    PyBuffer_Release(&bo.v);
    if (rc < 0) { /* not reached: the arguments were checked above */
        Py_DECREF(bo.arr);
        PyErr_SetString(PyExc_ValueError, "accelerometer assist batch: missing gyro or time");
        return NULL;
    }
    return bo.arr;
}

static PyObject *m2_reset(M2Object *self, PyObject *unused) {
    (void)unused;
    NB_PY_BUSY(self, NULL, "filter");
    nb_m2_reset(&self->st);
    Py_RETURN_NONE;
}

static PyObject *m2_state(M2Object *self, PyObject *unused) {
    (void)unused;
    NB_PY_BUSY(self, NULL, "filter");
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *m2_restore(M2Object *self, PyObject *obj) {
    nb_m2_state st;
    NB_PY_BUSY(self, NULL, "filter");
    if (nb_py_state_read(obj, &st, sizeof st, "FluxgateAssistedAccel", 1) < 0) return NULL;
    if (!nb_m2_settings_valid(&st.s)) {
        PyErr_SetString(PyExc_ValueError, "FluxgateAssistedAccel.restore: the state's settings are not valid");
        return NULL;
    }
    self->st = st;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(m2_sizeof_state, nb_m2_state)

static PyObject *m2_get_form(M2Object *self, void *c) {
    (void)c;
    return PyUnicode_FromString(form_names[self->st.s.form]);
}
static PyObject *m2_get_gain(M2Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.s.gain);
}
static PyObject *m2_get_paper_min(M2Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.s.paper_min_ut);
}
static PyObject *m2_get_g(M2Object *self, void *c) {
    (void)c;
    return vec3(self->st.g);
}
static PyObject *m2_get_t_last(M2Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.t_last);
}
static int m2_set_t_last(M2Object *self, PyObject *v, void *c) {
    (void)c;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the filter is running a batch in another thread");
        return -1;
    }
    return set_time(&self->st.t_last, v);
}

static PyMethodDef m2_methods[] = {
    {"update", (PyCFunction)(void (*)(void))m2_update, METH_VARARGS | METH_KEYWORDS,
     "update(acc, mag, gyr=None, dt=0.0) -> ndarray (3,): one sample (FluxgateAssistedAccel.update)."},
    {"batch", (PyCFunction)(void (*)(void))m2_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(acc, mag, gyr=None, time=None) -> ndarray (n, 3) (FluxgateAssistedAccel.batch; continues from "
     "t_last)."},
    {"reset", (PyCFunction)m2_reset, METH_NOARGS, "reset(): forget the estimate."},
    {"state", (PyCFunction)m2_state, METH_NOARGS, "state() -> bytes: the raw nb_m2_state."},
    {"restore", (PyCFunction)m2_restore, METH_O, "restore(bytes): set the raw nb_m2_state."},
    {"sizeof_state", (PyCFunction)m2_sizeof_state, METH_NOARGS | METH_STATIC, "sizeof(nb_m2_state) in bytes."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef m2_getset[] = {
    {"form", (getter)m2_get_form, NULL, "'gyro', 'rotation', 'paper' or 'off'", NULL},
    {"gain", (getter)m2_get_gain, NULL, "kappa", NULL},
    {"paper_min_ut", (getter)m2_get_paper_min, NULL, "the paper form's |B| floor, uT", NULL},
    {"g", (getter)m2_get_g, NULL, "the estimate, m/s^2 (a copy; NaN: none)", NULL},
    {"t_last", (getter)m2_get_t_last, (setter)m2_set_t_last, "time of the last sample of the previous batch", NULL},
    {"_t_last", (getter)m2_get_t_last, (setter)m2_set_t_last, "alias of t_last (the Python class's name)", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject M2Type = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._prefilter.FluxgateAssistedAccel",
    .tp_basicsize = sizeof(M2Object),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "M2 fluxgate-assisted accelerometers in C (nb_m2): FluxgateAssistedAccel(settings=None, *, "
              "form='rotation', gain=0.2, paper_min_ut=2.0).",
    .tp_methods = m2_methods,
    .tp_getset = m2_getset,
    .tp_init = (initproc)m2_init,
    .tp_new = m2_new,
};

/* ================================================================== KF2 */
typedef struct {
    PyObject_HEAD
    nb_kf2_state st;
    int busy;
} KF2Object;

static PyObject *kf2_new(PyTypeObject *type, PyObject *args, PyObject *kwargs) {
    KF2Object *self = (KF2Object *)type->tp_alloc(type, 0);
    (void)args;
    (void)kwargs;
    if (self) nb_kf2_init(&self->st, NULL);
    return (PyObject *)self;
}

static int kf2_init(KF2Object *self, PyObject *args, PyObject *kwargs) {
    static const char *const names[] = {"accel_sigma_ms2", "jerk_sigma", "max_rop_m_per_h",
                                        "rop_walk_m_per_h_per_sqrt_s", "start_md_m", "accel_decay_s",
                                        "rop_window_s", NULL};
    nb_kf2_settings s = NB_KF2_SETTINGS_DEFAULT;
    PyObject *settings, *sig;
    int err;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the filter is running a batch in another thread");
        return -1;
    }
    if (settings_arg(args, &settings, "DepthFilter") < 0 || check_keywords(kwargs, names, "DepthFilter") < 0)
        return -1;
    if (setting_double(kwargs, settings, "jerk_sigma", &s.jerk_sigma) < 0 ||
        setting_double(kwargs, settings, "max_rop_m_per_h", &s.max_rop_m_per_h) < 0 ||
        setting_double(kwargs, settings, "rop_walk_m_per_h_per_sqrt_s", &s.rop_walk_m_per_h_per_sqrt_s) < 0 ||
        setting_double(kwargs, settings, "start_md_m", &s.start_md_m) < 0 ||
        setting_double(kwargs, settings, "accel_decay_s", &s.accel_decay_s) < 0 ||
        setting_double(kwargs, settings, "rop_window_s", &s.rop_window_s) < 0)
        return -1;
    sig = setting(kwargs, settings, "accel_sigma_ms2", &err);
    if (err) return -1;
    if (sig && sig != Py_None) {
        if (to_double(sig, &s.accel_sigma_ms2, "accel_sigma_ms2") < 0) {
            Py_DECREF(sig);
            return -1;
        }
        s.have_accel_sigma = 1;
    }
    Py_XDECREF(sig);
    nb_kf2_init(&self->st, &s);
    return 0;
}

static PyObject *kf2_update(KF2Object *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"dt", "a_axial", "accel_var", "md_known", "at_rest", NULL};
    PyObject *od, *oa, *ov, *om = NULL, *orest = NULL;
    double dt, a, var = NAN, md_known = NAN, md, rop;
    int rest = 0;
    NB_PY_BUSY(self, NULL, "filter");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOO|OO:update", kwlist, &od, &oa, &ov, &om, &orest)) return NULL;
    if (to_double(od, &dt, "dt") < 0 || to_double(oa, &a, "a_axial") < 0) return NULL;
    /* accel_var is read only without accel_sigma_ms2 (as float(accel_var) in the reference) */
    if ((ov != Py_None || !self->st.s.have_accel_sigma) && to_double(ov, &var, "accel_var") < 0) return NULL;
    if (om != NULL && om != Py_None && to_double(om, &md_known, "md_known") < 0) return NULL;
    if (orest != NULL && (rest = PyObject_IsTrue(orest)) < 0) return NULL;
    nb_kf2_step(&self->st, dt, a, var, md_known, rest, &md, &rop);
    return Py_BuildValue("(dd)", md, rop);
}

static PyObject *kf2_batch(KF2Object *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"time", "a_axial", "accel_var", "md_known", "at_rest", NULL};
    PyObject *ot, *oa, *ov, *om = Py_None, *orest = Py_None, *res;
    buf_t bt, ba, bv, bm, br, bmd, brop;
    Py_ssize_t n;
    double var_all = NAN;
    int fail = 1;
    NB_PY_BUSY(self, NULL, "filter");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOO|OO:batch", kwlist, &ot, &oa, &ov, &om, &orest)) return NULL;
    bt.held = ba.held = bv.held = bm.held = br.held = bmd.held = brop.held = 0;
    bt.arr = ba.arr = bv.arr = bm.arr = br.arr = bmd.arr = brop.arr = NULL;
    if (buf_in(ot, 0, &bt, "time") < 0) goto done;
    if (bt.v.ndim != 1) {
        PyErr_SetString(PyExc_ValueError, "time: expected a 1-D array");
        goto done;
    }
    n = bt.v.shape[0];
    if (buf_rows(oa, 0, &ba, n, 0, "a_axial") < 0) goto done;
    if (buf_in(ov, 0, &bv, "accel_var") < 0) goto done;
    if (bv.v.ndim == 0) { /* one variance for every row (np.ndim(accel_var) == 0) */
        var_all = *(const double *)bv.v.buf;
        buf_release(&bv);
    } else if (buf_shape(&bv, n, 0, "accel_var") < 0) {
        goto done;
    }
    if (om != Py_None && buf_rows(om, 0, &bm, n, 0, "md_known") < 0) goto done;
    if (orest != Py_None && buf_rows(orest, 1, &br, n, 0, "at_rest") < 0) goto done;
    if (buf_out(&bmd, n, 0) < 0 || buf_out(&brop, n, 0) < 0) goto done;
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    nb_kf2_batch(&self->st, (long)n, (const nb_stamp *)bt.v.buf, (const nb_real *)ba.v.buf,
                 bv.held ? (const nb_real *)bv.v.buf : NULL, var_all, bm.held ? (const nb_real *)bm.v.buf : NULL,
                 br.held ? (const unsigned char *)br.v.buf : NULL, (nb_real *)bmd.v.buf, (nb_real *)brop.v.buf);
    Py_END_ALLOW_THREADS
    self->busy = 0;
    fail = 0;
done:
    buf_release(&bt);
    buf_release(&ba);
    buf_release(&bv);
    buf_release(&bm);
    buf_release(&br);
    if (bmd.held) PyBuffer_Release(&bmd.v);
    if (brop.held) PyBuffer_Release(&brop.v);
    bmd.held = brop.held = 0;
    res = fail ? NULL : PyTuple_Pack(2, bmd.arr, brop.arr);
    Py_XDECREF(bmd.arr);
    Py_XDECREF(brop.arr);
    return res;
}

static PyObject *kf2_state(KF2Object *self, PyObject *unused) {
    (void)unused;
    NB_PY_BUSY(self, NULL, "filter");
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *kf2_restore(KF2Object *self, PyObject *obj) {
    NB_PY_BUSY(self, NULL, "filter");
    if (nb_py_state_read(obj, &self->st, sizeof self->st, "DepthFilter", 1) < 0) return NULL;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(kf2_sizeof_state, nb_kf2_state)

static PyObject *kf2_get_x(KF2Object *self, void *c) {
    (void)c;
    return vec3(self->st.x);
}
static PyObject *kf2_get_P(KF2Object *self, void *c) {
    buf_t b;
    (void)c;
    if (buf_out(&b, 3, 3) < 0) return NULL;
    memcpy(b.v.buf, &self->st.P[0][0], 9 * sizeof(double));
    PyBuffer_Release(&b.v);
    return b.arr;
}
static PyObject *kf2_get_have_depth(KF2Object *self, void *c) {
    (void)c;
    return PyBool_FromLong(self->st.have_depth);
}
static PyObject *kf2_get_t_last(KF2Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.t_last);
}
static int kf2_set_t_last(KF2Object *self, PyObject *v, void *c) {
    (void)c;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the filter is running a batch in another thread");
        return -1;
    }
    return set_time(&self->st.t_last, v);
}
static PyObject *kf2_get_accel_sigma(KF2Object *self, void *c) {
    (void)c;
    if (!self->st.s.have_accel_sigma) Py_RETURN_NONE;
    return PyFloat_FromDouble(self->st.s.accel_sigma_ms2);
}

#define KF2_SETTING_GETTER(field)                                      \
    static PyObject *kf2_get_##field(KF2Object *self, void *c) {      \
        (void)c;                                                       \
        return PyFloat_FromDouble(self->st.s.field);                   \
    }
KF2_SETTING_GETTER(jerk_sigma)
KF2_SETTING_GETTER(max_rop_m_per_h)
KF2_SETTING_GETTER(rop_walk_m_per_h_per_sqrt_s)
KF2_SETTING_GETTER(start_md_m)
KF2_SETTING_GETTER(accel_decay_s)
KF2_SETTING_GETTER(rop_window_s)

static PyMethodDef kf2_methods[] = {
    {"update", (PyCFunction)(void (*)(void))kf2_update, METH_VARARGS | METH_KEYWORDS,
     "update(dt, a_axial, accel_var, md_known=nan, at_rest=False) -> (md, rop): one sample (DepthFilter.update)."},
    {"batch", (PyCFunction)(void (*)(void))kf2_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(time, a_axial, accel_var, md_known=None, at_rest=None) -> (md, rop) (DepthFilter.batch; continues "
     "from t_last)."},
    {"state", (PyCFunction)kf2_state, METH_NOARGS, "state() -> bytes: the raw nb_kf2_state."},
    {"restore", (PyCFunction)kf2_restore, METH_O, "restore(bytes): set the raw nb_kf2_state."},
    {"sizeof_state", (PyCFunction)kf2_sizeof_state, METH_NOARGS | METH_STATIC, "sizeof(nb_kf2_state) in bytes."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef kf2_getset[] = {
    {"x", (getter)kf2_get_x, NULL, "(depth m, rate m/s, acceleration m/s^2), a copy", NULL},
    {"P", (getter)kf2_get_P, NULL, "covariance (3, 3), a copy", NULL},
    {"have_depth", (getter)kf2_get_have_depth, NULL, "a depth has been known (depth tracking)", NULL},
    {"accel_sigma_ms2", (getter)kf2_get_accel_sigma, NULL, "setting (None: the per-sample variance)", NULL},
    {"jerk_sigma", (getter)kf2_get_jerk_sigma, NULL, "setting", NULL},
    {"max_rop_m_per_h", (getter)kf2_get_max_rop_m_per_h, NULL, "setting", NULL},
    {"rop_walk_m_per_h_per_sqrt_s", (getter)kf2_get_rop_walk_m_per_h_per_sqrt_s, NULL, "setting", NULL},
    {"start_md_m", (getter)kf2_get_start_md_m, NULL, "setting", NULL},
    {"accel_decay_s", (getter)kf2_get_accel_decay_s, NULL, "setting", NULL},
    {"rop_window_s", (getter)kf2_get_rop_window_s, NULL, "setting", NULL},
    {"t_last", (getter)kf2_get_t_last, (setter)kf2_set_t_last, "time of the last sample of the previous batch", NULL},
    {"_t_last", (getter)kf2_get_t_last, (setter)kf2_set_t_last, "alias of t_last (the Python class's name)", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject KF2Type = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._prefilter.DepthFilter",
    .tp_basicsize = sizeof(KF2Object),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "KF2 depth filter in C (nb_kf2): DepthFilter(settings=None, *, accel_sigma_ms2=None, jerk_sigma=1e-6, "
              "max_rop_m_per_h=400.0, rop_walk_m_per_h_per_sqrt_s=2.0, start_md_m=0.0, accel_decay_s=10.0, "
              "rop_window_s=10.0).",
    .tp_methods = kf2_methods,
    .tp_getset = kf2_getset,
    .tp_init = (initproc)kf2_init,
    .tp_new = kf2_new,
};

/* ================================================================== module */
static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "_prefilter",
    "Compiled cores of M3 (RotationCompensator), M2 (FluxgateAssistedAccel) and KF2 (DepthFilter); "
    "see nb_m3.h, nb_m2.h, nb_kf2.h.",
    -1, NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__prefilter(void) {
    PyObject *m, *np, *f64, *bl;
    np = PyImport_ImportModule("numpy");
    if (np == NULL) return NULL;
    np_asarray = PyObject_GetAttrString(np, "asarray");
    np_empty = PyObject_GetAttrString(np, "empty");
    f64 = PyObject_GetAttrString(np, "float64");
    bl = PyObject_GetAttrString(np, "bool_");
    Py_DECREF(np);
    if (np_asarray == NULL || np_empty == NULL || f64 == NULL || bl == NULL) return NULL;
    kw_float64 = Py_BuildValue("{sOss}", "dtype", f64, "order", "C");
    kw_bool = Py_BuildValue("{sOss}", "dtype", bl, "order", "C");
    Py_DECREF(f64);
    Py_DECREF(bl);
    if (kw_float64 == NULL || kw_bool == NULL) return NULL;
    if (PyType_Ready(&M3Type) < 0 || PyType_Ready(&M2Type) < 0 || PyType_Ready(&KF2Type) < 0) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    Py_INCREF(&M3Type);
    Py_INCREF(&M2Type);
    Py_INCREF(&KF2Type);
    if (PyModule_AddObject(m, "RotationCompensator", (PyObject *)&M3Type) < 0 ||
        PyModule_AddObject(m, "FluxgateAssistedAccel", (PyObject *)&M2Type) < 0 ||
        PyModule_AddObject(m, "DepthFilter", (PyObject *)&KF2Type) < 0 ||
        PyModule_AddIntConstant(m, "FORM_GYRO", NB_M2_GYRO) < 0 ||
        PyModule_AddIntConstant(m, "FORM_ROTATION", NB_M2_ROTATION) < 0 ||
        PyModule_AddIntConstant(m, "FORM_PAPER", NB_M2_PAPER) < 0 ||
        PyModule_AddIntConstant(m, "FORM_OFF", NB_M2_OFF) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
