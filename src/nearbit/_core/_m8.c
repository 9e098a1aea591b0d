/*
 * _m8.c: the CPython layer over nb_m8 (C API + buffer protocol, no numpy headers).
 *
 * One extension type, MagneticCorrector, that owns its nb_m8_state (the C struct is embedded
 * in the object; nothing is copied from or to Python attributes):
 *
 *   MagneticCorrector(total_field_ut, *, method='lsq', radius='field', revs_per_fit=1.0,
 *                     min_rpm=5.0, window_max=8192, radius_tolerance=0.35,
 *                     max_residual_ut=0.5, max_bz_change_ut=1.0, smoothing_fits=8,
 *                     dead_axis_ut=0.05)
 *       the keywords and defaults of MagneticCorrectionSettings
 *   update(t, mag, omega_z, dt, gap=False) -> float64 array (3,): one sample
 *   batch(time, mag, omega_z, gap=None) -> (mag_corrected (n, 3), corrections (n, 4),
 *       valid (n,) bool), as MagneticInterferenceCorrector.batch; dead_rows (n,) bool is then
 *       set. Inputs are taken as C-contiguous float64 (gap: bool), converted when they are
 *       not; the loop runs without the GIL; dt from the previous sample (the first of a batch
 *       continues from the last sample seen), as the Python class does.
 *   state() -> bytes, restore(bytes): the raw nb_m8_state (checkpoints; same build only)
 *   sizeof_state() -> int (also a module function, with sizeof_settings())
 *   read-only: correction (offset_x, offset_y, scale_x, scale_y), valid, fit_time,
 *   dead_axes (set of 'x', 'y'), n_fits, n_rejected, t_last, count, angle, total_field_ut,
 *   dead_rows
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

#include "nb_m8.h"
#include "nb_py.h"

static PyObject *np_empty, *np_ascontig, *str_float64, *str_bool;

typedef struct {
    PyObject_HEAD
    nb_m8_state st;
    PyObject *dead_rows;
} M8Object;

/* ------------------------------------------------------------------ buffers */
/* obj as a C-contiguous array of the given dtype (a new reference held in *arr), its buffer
 * in v; n_items: the expected number of items (-1: any, 1-D) */
static int get_input(PyObject *obj, PyObject *dtype, Py_buffer *v, PyObject **arr, Py_ssize_t itemsize,
                     Py_ssize_t n_items, const char *what) {
    *arr = PyObject_CallFunctionObjArgs(np_ascontig, obj, dtype, NULL);
    if (*arr == NULL) return -1;
    if (PyObject_GetBuffer(*arr, v, PyBUF_C_CONTIGUOUS) < 0) {
        Py_CLEAR(*arr);
        return -1;
    }
    if (v->itemsize != itemsize || (n_items >= 0 && v->len != n_items * itemsize)) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, n_items, v->len / v->itemsize);
        PyBuffer_Release(v);
        Py_CLEAR(*arr);
        return -1;
    }
    return 0;
}

/* a new numpy array of the given shape and dtype, its writable buffer in v */
static PyObject *new_output(PyObject *shape, PyObject *dtype, Py_buffer *v) {
    PyObject *arr = PyObject_CallFunctionObjArgs(np_empty, shape, dtype, NULL);
    if (arr == NULL) return NULL;
    if (PyObject_GetBuffer(arr, v, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) {
        Py_DECREF(arr);
        return NULL;
    }
    return arr;
}

/* ------------------------------------------------------------------ type */
static int m8_init(M8Object *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"total_field_ut", "method", "radius", "revs_per_fit", "min_rpm", "window_max",
                             "radius_tolerance", "max_residual_ut", "max_bz_change_ut", "smoothing_fits",
                             "dead_axis_ut", NULL};
    const char *method = "lsq", *radius = "field";
    double total, revs = 1.0, min_rpm = 5.0, rtol = 0.35, max_res = 0.5, max_bz = 1.0, dead_ut = 0.05;
    int window_max = 8192, smoothing = 8;
    nb_m8_settings s;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "d|$ssddidddid:MagneticCorrector", kwlist, &total, &method,
                                     &radius, &revs, &min_rpm, &window_max, &rtol, &max_res, &max_bz, &smoothing,
                                     &dead_ut))
        return -1;
    if (strcmp(method, "lsq") == 0) s.method = NB_M8_LSQ;
    else if (strcmp(method, "minmax") == 0) s.method = NB_M8_MINMAX;
    else if (strcmp(method, "off") == 0) s.method = NB_M8_OFF;
    else {
        PyErr_Format(PyExc_ValueError, "magnetic correction method must be lsq, minmax or off, not '%s'", method);
        return -1;
    }
    if (strcmp(radius, "field") == 0) s.radius = NB_M8_RADIUS_FIELD;
    else if (strcmp(radius, "mean") == 0) s.radius = NB_M8_RADIUS_MEAN;
    else {
        PyErr_Format(PyExc_ValueError, "magnetic correction radius must be field or mean, not '%s'", radius);
        return -1;
    }
    if (window_max < 1 || window_max > (1 << 30)) {
        PyErr_SetString(PyExc_ValueError, "window_max: 1 to 2**30 samples");
        return -1;
    }
    s.revs_per_fit = (nb_real)revs;
    s.min_rpm = (nb_real)min_rpm;
    s.radius_tolerance = (nb_real)rtol;
    s.max_residual_ut = (nb_real)max_res;
    s.max_bz_change_ut = (nb_real)max_bz;
    s.dead_axis_ut = (nb_real)dead_ut;
    s.window_max = (int32_t)window_max;
    s.smoothing_fits = (int32_t)smoothing;
    nb_m8_init(&self->st, &s, (nb_real)total);
    Py_XSETREF(self->dead_rows, NULL);
    return 0;
}

static void m8_dealloc(M8Object *self) {
    Py_XDECREF(self->dead_rows);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *m8_update(M8Object *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"t", "mag", "omega_z", "dt", "gap", NULL};
    double t, w, dt;
    int gap = 0, i;
    PyObject *mag, *arr, *out, *shape;
    Py_buffer v, o;
    nb_real m[3], r[3];
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "dOdd|p:update", kwlist, &t, &mag, &w, &dt, &gap)) return NULL;
    if (get_input(mag, str_float64, &v, &arr, 8, 3, "mag") < 0) return NULL;
    for (i = 0; i < 3; ++i) m[i] = (nb_real)((const double *)v.buf)[i];
    PyBuffer_Release(&v);
    Py_DECREF(arr);
    nb_m8_update(&self->st, (nb_time)t, m, (nb_real)w, (nb_real)dt, gap, r);
    shape = Py_BuildValue("(n)", (Py_ssize_t)3);
    if (shape == NULL) return NULL;
    out = new_output(shape, str_float64, &o);
    Py_DECREF(shape);
    if (out == NULL) return NULL;
    for (i = 0; i < 3; ++i) ((double *)o.buf)[i] = (double)r[i];
    PyBuffer_Release(&o);
    return out;
}

static PyObject *m8_batch(M8Object *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"time", "mag", "omega_z", "gap", NULL};
    PyObject *time_o, *mag_o, *w_o, *gap_o = Py_None;
    PyObject *in_arr[4] = {NULL, NULL, NULL, NULL}, *out_arr[4] = {NULL, NULL, NULL, NULL};
    Py_buffer in_v[4], out_v[4];
    int held_in[4] = {0, 0, 0, 0}, held_out[4] = {0, 0, 0, 0};
    PyObject *result = NULL, *shape;
    Py_ssize_t n;
    int j;
    nb_m8_state st;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOO|O:batch", kwlist, &time_o, &mag_o, &w_o, &gap_o)) return NULL;
    if (get_input(time_o, str_float64, &in_v[0], &in_arr[0], 8, -1, "time") < 0) goto done;
    held_in[0] = 1;
    if (in_v[0].ndim != 1) {
        PyErr_SetString(PyExc_ValueError, "time: expected a 1-D array");
        goto done;
    }
    n = in_v[0].len / 8;
    if (get_input(mag_o, str_float64, &in_v[1], &in_arr[1], 8, 3 * n, "mag") < 0) goto done;
    held_in[1] = 1;
    if (get_input(w_o, str_float64, &in_v[2], &in_arr[2], 8, n, "omega_z") < 0) goto done;
    held_in[2] = 1;
    if (gap_o != Py_None) {
        if (get_input(gap_o, str_bool, &in_v[3], &in_arr[3], 1, n, "gap") < 0) goto done;
        held_in[3] = 1;
    }
    for (j = 0; j < 4; ++j) {
        shape = j == 0 ? Py_BuildValue("(nn)", n, (Py_ssize_t)3)
                : j == 1 ? Py_BuildValue("(nn)", n, (Py_ssize_t)4) : Py_BuildValue("(n)", n);
        if (shape == NULL) goto done;
        out_arr[j] = new_output(shape, j < 2 ? str_float64 : str_bool, &out_v[j]);
        Py_DECREF(shape);
        if (out_arr[j] == NULL) goto done;
        held_out[j] = 1;
    }
    memcpy(&st, &self->st, sizeof st);
    Py_BEGIN_ALLOW_THREADS
    {
        const double *tm = (const double *)in_v[0].buf, *mg = (const double *)in_v[1].buf;
        const double *wz = (const double *)in_v[2].buf;
        const unsigned char *gp = held_in[3] ? (const unsigned char *)in_v[3].buf : NULL;
        double *o = (double *)out_v[0].buf, *c = (double *)out_v[1].buf;
        unsigned char *va = (unsigned char *)out_v[2].buf, *de = (unsigned char *)out_v[3].buf;
        double prev = n > 0 ? (isfinite(st.t_last) ? st.t_last : tm[0]) : 0.0;
        Py_ssize_t k;
        int i;
        for (k = 0; k < n; ++k) {
            nb_real m[3], r[3];
            double dt = tm[k] - prev;
            prev = tm[k];
            for (i = 0; i < 3; ++i) m[i] = (nb_real)mg[3 * k + i];
            nb_m8_update(&st, tm[k], m, (nb_real)wz[k], (nb_real)dt, gp ? gp[k] != 0 : 0, r);
            for (i = 0; i < 3; ++i) o[3 * k + i] = (double)r[i];
            for (i = 0; i < 4; ++i) c[4 * k + i] = (double)st.corr[i];
            va[k] = (unsigned char)(st.valid != 0);
            de[k] = (unsigned char)(st.dead != 0);
        }
    }
    Py_END_ALLOW_THREADS
    memcpy(&self->st, &st, sizeof st);
    Py_INCREF(out_arr[3]);
    Py_XSETREF(self->dead_rows, out_arr[3]);
    result = PyTuple_Pack(3, out_arr[0], out_arr[1], out_arr[2]);
done:
    for (j = 0; j < 4; ++j) {
        if (held_in[j]) PyBuffer_Release(&in_v[j]);
        if (held_out[j]) PyBuffer_Release(&out_v[j]);
        Py_XDECREF(in_arr[j]);
        Py_XDECREF(out_arr[j]);
    }
    return result;
}

static PyObject *m8_state(M8Object *self, PyObject *unused) {
    (void)unused;
    return nb_py_state_bytes(&self->st, sizeof(nb_m8_state));
}

static PyObject *m8_restore(M8Object *self, PyObject *arg) {
    Py_buffer v;
    nb_m8_state st;
    if (PyObject_GetBuffer(arg, &v, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (v.len != (Py_ssize_t)sizeof(nb_m8_state)) {
        PyErr_Format(PyExc_ValueError, "restore: expected %zd bytes of state, got %zd",
                     (Py_ssize_t)sizeof(nb_m8_state), v.len);
        PyBuffer_Release(&v);
        return NULL;
    }
    memcpy(&st, v.buf, sizeof st);
    PyBuffer_Release(&v);
    if (st.s.method < NB_M8_LSQ || st.s.method > NB_M8_OFF || st.s.radius < NB_M8_RADIUS_FIELD ||
        st.s.radius > NB_M8_RADIUS_MEAN || st.s.window_max < 1 || st.s.window_max > (1 << 30) || st.count < 0 ||
        st.count > st.s.window_max + 1) {
        PyErr_SetString(PyExc_ValueError, "restore: not the state of a MagneticCorrector");
        return NULL;
    }
    memcpy(&self->st, &st, sizeof st);
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(mod_sizeof_state, nb_m8_state)

NB_PY_SIZEOF(mod_sizeof_settings, nb_m8_settings)

/* ------------------------------------------------------------------ attributes */
static PyObject *get_correction(M8Object *self, void *c) {
    (void)c;
    return Py_BuildValue("(dddd)", (double)self->st.corr[0], (double)self->st.corr[1], (double)self->st.corr[2],
                         (double)self->st.corr[3]);
}
static PyObject *get_valid(M8Object *self, void *c) {
    (void)c;
    return PyBool_FromLong(self->st.valid);
}
static PyObject *get_fit_time(M8Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.corr_time);
}
static PyObject *get_t_last(M8Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.t_last);
}
static PyObject *get_angle(M8Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble((double)self->st.angle);
}
static PyObject *get_total(M8Object *self, void *c) {
    (void)c;
    return PyFloat_FromDouble((double)self->st.total);
}
static PyObject *get_n_fits(M8Object *self, void *c) {
    (void)c;
    return PyLong_FromLong((long)self->st.n_fits);
}
static PyObject *get_n_rejected(M8Object *self, void *c) {
    (void)c;
    return PyLong_FromLong((long)self->st.n_rejected);
}
static PyObject *get_count(M8Object *self, void *c) {
    (void)c;
    return PyLong_FromLong((long)self->st.count);
}
static PyObject *get_dead_axes(M8Object *self, void *c) {
    PyObject *s = PySet_New(NULL), *x = NULL;
    (void)c;
    if (s == NULL) return NULL;
    if (self->st.dead & NB_M8_DEAD_X) {
        x = PyUnicode_FromString("x");
        if (x == NULL || PySet_Add(s, x) < 0) goto fail;
        Py_DECREF(x);
    }
    if (self->st.dead & NB_M8_DEAD_Y) {
        x = PyUnicode_FromString("y");
        if (x == NULL || PySet_Add(s, x) < 0) goto fail;
        Py_DECREF(x);
    }
    return s;
fail:
    Py_XDECREF(x);
    Py_DECREF(s);
    return NULL;
}
static PyObject *get_dead_rows(M8Object *self, void *c) {
    (void)c;
    if (self->dead_rows == NULL) {
        PyObject *shape = Py_BuildValue("(n)", (Py_ssize_t)0), *arr;
        if (shape == NULL) return NULL;
        arr = PyObject_CallFunctionObjArgs(np_empty, shape, str_bool, NULL);
        Py_DECREF(shape);
        return arr;
    }
    Py_INCREF(self->dead_rows);
    return self->dead_rows;
}

static PyGetSetDef m8_getset[] = {
    {"correction", (getter)get_correction, NULL, "(offset_x, offset_y, scale_x, scale_y) in use", NULL},
    {"valid", (getter)get_valid, NULL, "a fit has been accepted", NULL},
    {"fit_time", (getter)get_fit_time, NULL, "time of the last accepted fit (NaN: none)", NULL},
    {"t_last", (getter)get_t_last, NULL, "time of the last sample seen (NaN: none)", NULL},
    {"angle", (getter)get_angle, NULL, "rotation over the current window, rad", NULL},
    {"total_field_ut", (getter)get_total, NULL, "the total field F, uT", NULL},
    {"n_fits", (getter)get_n_fits, NULL, "accepted fits", NULL},
    {"n_rejected", (getter)get_n_rejected, NULL, "rejected windows", NULL},
    {"count", (getter)get_count, NULL, "samples in the current window", NULL},
    {"dead_axes", (getter)get_dead_axes, NULL, "radial axes found dead ('x', 'y')", NULL},
    {"dead_rows", (getter)get_dead_rows, NULL, "per row of the last batch: a radial axis was dead", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyMethodDef m8_methods[] = {
    {"update", (PyCFunction)(void (*)(void))m8_update, METH_VARARGS | METH_KEYWORDS,
     "update(t, mag, omega_z, dt, gap=False) -> corrected reading (3,)"},
    {"batch", (PyCFunction)(void (*)(void))m8_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(time, mag, omega_z, gap=None) -> (mag_corrected (n, 3), corrections (n, 4), valid (n,))"},
    {"state", (PyCFunction)m8_state, METH_NOARGS, "state() -> bytes: the raw nb_m8_state"},
    {"restore", (PyCFunction)m8_restore, METH_O, "restore(bytes): set the state saved by state()"},
    {"sizeof_state", (PyCFunction)mod_sizeof_state, METH_NOARGS | METH_STATIC, "sizeof(nb_m8_state) in bytes"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject M8Type = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "nearbit._core._m8.MagneticCorrector",
    .tp_basicsize = sizeof(M8Object),
    .tp_dealloc = (destructor)m8_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "M8 fluxgate interference correction, the compiled core (nb_m8.h) owning its state.\n\n"
              "MagneticCorrector(total_field_ut, *, method='lsq', radius='field', revs_per_fit=1.0, min_rpm=5.0, "
              "window_max=8192, radius_tolerance=0.35, max_residual_ut=0.5, max_bz_change_ut=1.0, "
              "smoothing_fits=8, dead_axis_ut=0.05)",
    .tp_methods = m8_methods,
    .tp_getset = m8_getset,
    .tp_init = (initproc)m8_init,
    .tp_new = PyType_GenericNew,
};

static PyMethodDef module_methods[] = {
    {"sizeof_state", mod_sizeof_state, METH_NOARGS, "sizeof(nb_m8_state) in bytes."},
    {"sizeof_settings", mod_sizeof_settings, METH_NOARGS, "sizeof(nb_m8_settings) in bytes."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_m8",
                                       "Compiled core of nearbit's M8 interference correction (see nb_m8.h).", -1,
                                       module_methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__m8(void) {
    PyObject *m;
    if (nb_py_numpy(&np_empty, &np_ascontig, "ascontiguousarray") < 0) return NULL;
    str_float64 = PyUnicode_InternFromString("float64");
    str_bool = PyUnicode_InternFromString("bool");
    if (str_float64 == NULL || str_bool == NULL) return NULL;
    if (PyType_Ready(&M8Type) < 0) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    Py_INCREF(&M8Type);
    if (PyModule_AddObject(m, "MagneticCorrector", (PyObject *)&M8Type) < 0 ||
        PyModule_AddIntConstant(m, "LSQ", NB_M8_LSQ) < 0 || PyModule_AddIntConstant(m, "MINMAX", NB_M8_MINMAX) < 0 ||
        PyModule_AddIntConstant(m, "OFF", NB_M8_OFF) < 0) {
        Py_DECREF(&M8Type);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
