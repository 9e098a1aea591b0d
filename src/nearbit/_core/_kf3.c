/*
 * _kf3.c: the CPython layer over nb_kf3 (C API + buffer protocol, no numpy headers; numpy's
 * empty and ascontiguousarray are imported at module init).
 *
 * Two extension types own their C state (the nb_* struct is embedded in the object; nothing
 * is mirrored in Python attributes):
 *
 *   TrajectoryUKF(*, station_spacing_m=1.0, station_spacing_s=1.0,
 *                 curvature_sigma_deg_per_30m=3.0, curvature_sigma_deg_per_s=0.2,
 *                 min_measurement_sigma_deg=0.05, use_depth=True)
 *       station(ds, dt, inc, azi, sig_inc, sig_azi) -> None      (update: the same)
 *       batch(ds, dt, inc, azi, sig_inc, sig_azi) -> (x (n, 4), P (n, 4, 4)) after each station
 *       extrapolate(ds_since) -> (inc, azi)
 *       sigma_points() -> (pts (9, 4), cholesky: bool)
 *       x, P (read/write), n_stations, last_ds (read/write), use_depth, settings (read)
 *
 *   StationDriver(*, the same five settings)
 *       update(t, md, inc, azi, sig_inc, sig_azi) -> (inc, azi)
 *       batch(time, md, inc, azi, sig_inc, sig_azi) -> (inc, azi) arrays (md may be None)
 *       active -> None | 'depth' | 'time';  filter_state('depth' | 'time') -> dict
 *       n, sum, t_station, md_station, sig (read): the station bookkeeping
 *
 *   both: state() -> bytes, restore(bytes), sizeof_state() (also on the type)
 *
 * Module functions (one call of the C helpers each): axis(inc, azi), angles_of(t),
 * dogleg(t0, t1), constant_curvature_step(t_prev, t_cur, ratio), extrapolate_arc(x, last_ds,
 * ds_since) (rows). Array inputs are any array-like (converted to C-contiguous float64), the
 * batch loops run without the GIL (an object is refused while another thread is in its loop).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nb_py.h"
#include <string.h>

#include "nb_kf3.h"

#ifdef NB_SINGLE
#error "the Python binding is built on the double core"
#endif

static PyObject *np_empty, *np_ascontig, *str_float64;

/* ------------------------------------------------------------------ buffers */
/* A read view of obj as C-contiguous float64 (converted with numpy.ascontiguousarray when it
 * is not one); n < 0: any length (returned in *n). Release with in_release. */
typedef struct {
    Py_buffer view;
    PyObject *holder;
    int have;
} inbuf;

static int in_get(PyObject *obj, inbuf *b, Py_ssize_t *n, const char *what) {
    PyObject *arr;
    b->have = 0;
    b->holder = NULL;
    arr = PyObject_CallFunctionObjArgs(np_ascontig, obj, str_float64, NULL);
    if (arr == NULL) return -1;
    if (PyObject_GetBuffer(arr, &b->view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        Py_DECREF(arr);
        return -1;
    }
    b->holder = arr;
    b->have = 1;
    if (!nb_py_is_native(&b->view, 'd', 8) || b->view.ndim > 2) {
        PyErr_Format(PyExc_ValueError, "%s: expected float64 values", what);
        return -1;
    }
    if (*n >= 0 && b->view.len != *n * 8) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", what, *n, b->view.len / 8);
        return -1;
    }
    *n = b->view.len / 8;
    return 0;
}

static void in_release(inbuf *b) {
    if (b->have) PyBuffer_Release(&b->view);
    Py_XDECREF(b->holder);
    b->have = 0;
    b->holder = NULL;
}

static int read_fixed(PyObject *obj, double *out, Py_ssize_t n, const char *what) {
    inbuf b;
    Py_ssize_t m = n;
    if (in_get(obj, &b, &m, what) < 0) {
        in_release(&b);
        return -1;
    }
    memcpy(out, b.view.buf, (size_t)n * 8);
    in_release(&b);
    return 0;
}

/* a new float64 array of the given shape (a tuple), with a writable view */
static PyObject *new_array(PyObject *shape, Py_buffer *v) {
    PyObject *arr = PyObject_CallOneArg(np_empty, shape);
    if (arr == NULL) return NULL;
    if (PyObject_GetBuffer(arr, v, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) {
        Py_DECREF(arr);
        return NULL;
    }
    return arr;
}

static PyObject *array_of(const double *src, Py_ssize_t n0, Py_ssize_t n1) {
    Py_buffer v;
    PyObject *shape = n1 > 0 ? Py_BuildValue("(nn)", n0, n1) : Py_BuildValue("(n)", n0), *arr;
    if (shape == NULL) return NULL;
    arr = new_array(shape, &v);
    Py_DECREF(shape);
    if (arr == NULL) return NULL;
    memcpy(v.buf, src, (size_t)(n0 * (n1 > 0 ? n1 : 1)) * 8);
    PyBuffer_Release(&v);
    return arr;
}

/* ------------------------------------------------------------------ settings */
static char *kw_ukf[] = {"station_spacing_m", "station_spacing_s", "curvature_sigma_deg_per_30m",
                         "curvature_sigma_deg_per_s", "min_measurement_sigma_deg", "use_depth", NULL};
static char *kw_drv[] = {"station_spacing_m", "station_spacing_s", "curvature_sigma_deg_per_30m",
                         "curvature_sigma_deg_per_s", "min_measurement_sigma_deg", NULL};

static PyObject *settings_dict(const nb_kf3_settings *s) {
    return Py_BuildValue("{sdsdsdsdsd}", kw_ukf[0], s->station_spacing_m, kw_ukf[1], s->station_spacing_s, kw_ukf[2],
                         s->curvature_sigma_deg_per_30m, kw_ukf[3], s->curvature_sigma_deg_per_s, kw_ukf[4],
                         s->min_measurement_sigma_deg);
}

static PyObject *restore_into(void *dst, size_t size, PyObject *arg, const char *what) {
    if (nb_py_state_read(arg, dst, size, what, 0) < 0) return NULL;
    Py_RETURN_NONE;
}

/* ================================================================== TrajectoryUKF */
typedef struct {
    PyObject_HEAD nb_kf3_state st;
    int busy;
} UKFObject;

static PyObject *ukf_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    UKFObject *self = (UKFObject *)type->tp_alloc(type, 0);
    (void)args;
    (void)kw;
    if (self != NULL) {
        nb_kf3_init(&self->st, NULL, 1);
        self->busy = 0;
    }
    return (PyObject *)self;
}

static int ukf_init(UKFObject *self, PyObject *args, PyObject *kw) {
    nb_kf3_settings s = NB_KF3_SETTINGS_DEFAULT;
    int use_depth = 1;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "|$dddddp:TrajectoryUKF", kw_ukf, &s.station_spacing_m,
                                     &s.station_spacing_s, &s.curvature_sigma_deg_per_30m,
                                     &s.curvature_sigma_deg_per_s, &s.min_measurement_sigma_deg, &use_depth))
        return -1;
    if (nb_py_busy(self->busy, "filter")) return -1;
    nb_kf3_init(&self->st, &s, use_depth);
    return 0;
}

static PyObject *ukf_station(UKFObject *self, PyObject *args) {
    double ds, dt, inc, azi, si, sa;
    if (!PyArg_ParseTuple(args, "dddddd:station", &ds, &dt, &inc, &azi, &si, &sa)) return NULL;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    nb_kf3_station(&self->st, ds, dt, inc, azi, si, sa);
    Py_RETURN_NONE;
}

static PyObject *ukf_batch(UKFObject *self, PyObject *args) {
    PyObject *o[6], *xs = NULL, *ps = NULL, *shape;
    inbuf b[6];
    Py_buffer vx, vp;
    static const char *names[6] = {"ds", "dt", "inc", "azi", "sig_inc", "sig_azi"};
    const double *in[6];
    Py_ssize_t n = -1, k;
    int i;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "OOOOOO:batch", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5])) return NULL;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    for (i = 0; i < 6; ++i) {
        if (in_get(o[i], &b[i], &n, names[i]) < 0 || b[i].view.ndim != 1) {
            if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "%s: expected a 1-D array", names[i]);
            goto done;
        }
        in[i] = (const double *)b[i].view.buf;
    }
    shape = Py_BuildValue("(ni)", n, 4);
    if (shape == NULL) goto done;
    xs = new_array(shape, &vx);
    Py_DECREF(shape);
    if (xs == NULL) goto done;
    shape = Py_BuildValue("(nii)", n, 4, 4);
    if (shape == NULL) goto done;
    ps = new_array(shape, &vp);
    Py_DECREF(shape);
    if (ps == NULL) {
        PyBuffer_Release(&vx);
        Py_CLEAR(xs);
        goto done;
    }
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < n; ++k) {
        nb_kf3_station(&self->st, in[0][k], in[1][k], in[2][k], in[3][k], in[4][k], in[5][k]);
        memcpy((double *)vx.buf + 4 * k, self->st.x, 4 * sizeof(double));
        memcpy((double *)vp.buf + 16 * k, self->st.P, 16 * sizeof(double));
    }
    Py_END_ALLOW_THREADS
    self->busy = 0;
    PyBuffer_Release(&vx);
    PyBuffer_Release(&vp);
done:
    for (i = 0; i < 6; ++i) in_release(&b[i]);
    if (PyErr_Occurred()) {
        Py_XDECREF(xs);
        Py_XDECREF(ps);
        return NULL;
    }
    return Py_BuildValue("(NN)", xs, ps);
}

static PyObject *ukf_extrapolate(UKFObject *self, PyObject *args) {
    double ds, inc, azi;
    if (!PyArg_ParseTuple(args, "d:extrapolate", &ds)) return NULL;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    nb_kf3_extrapolate(&self->st, ds, &inc, &azi);
    return Py_BuildValue("(dd)", inc, azi);
}

static PyObject *ukf_sigma_points(UKFObject *self, PyObject *unused) {
    double pts[9][4];
    int chol;
    PyObject *arr;
    (void)unused;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    chol = nb_kf3_sigma_points(&self->st, pts);
    arr = array_of(&pts[0][0], 9, 4);
    if (arr == NULL) return NULL;
    return Py_BuildValue("(NO)", arr, chol ? Py_True : Py_False);
}

static PyObject *ukf_state(UKFObject *self, PyObject *unused) {
    (void)unused;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    return PyBytes_FromStringAndSize((const char *)&self->st, (Py_ssize_t)sizeof(nb_kf3_state));
}

static PyObject *ukf_restore(UKFObject *self, PyObject *arg) {
    nb_kf3_state tmp;
    PyObject *r;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    r = restore_into(&tmp, sizeof tmp, arg, "TrajectoryUKF");
    if (r == NULL) return NULL;
    if (tmp.n_stations < 0 || (tmp.use_depth != 0 && tmp.use_depth != 1)) {
        Py_DECREF(r);
        PyErr_SetString(PyExc_ValueError, "TrajectoryUKF.restore: not a TrajectoryUKF state");
        return NULL;
    }
    self->st = tmp;
    return r;
}

NB_PY_SIZEOF(ukf_sizeof_state, nb_kf3_state)

static PyObject *ukf_get_x(UKFObject *self, void *c) {
    (void)c;
    return array_of(self->st.x, 4, 0);
}

static int ukf_set_x(UKFObject *self, PyObject *v, void *c) {
    (void)c;
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "x cannot be deleted");
        return -1;
    }
    if (nb_py_busy(self->busy, "filter")) return -1;
    return read_fixed(v, self->st.x, 4, "x");
}

static PyObject *ukf_get_P(UKFObject *self, void *c) {
    (void)c;
    return array_of(&self->st.P[0][0], 4, 4);
}

static int ukf_set_P(UKFObject *self, PyObject *v, void *c) {
    (void)c;
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "P cannot be deleted");
        return -1;
    }
    if (nb_py_busy(self->busy, "filter")) return -1;
    return read_fixed(v, &self->st.P[0][0], 16, "P");
}

static PyObject *ukf_get_n(UKFObject *self, void *c) {
    (void)c;
    return PyLong_FromLong((long)self->st.n_stations);
}

static int ukf_set_n(UKFObject *self, PyObject *v, void *c) {
    long n;
    (void)c;
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "n_stations cannot be deleted");
        return -1;
    }
    n = PyLong_AsLong(v);
    if (n == -1 && PyErr_Occurred()) return -1;
    if (n < 0 || n > 0x7fffffffL) {
        PyErr_SetString(PyExc_ValueError, "n_stations: out of range");
        return -1;
    }
    if (nb_py_busy(self->busy, "filter")) return -1;
    self->st.n_stations = (int32_t)n;
    return 0;
}

static PyObject *ukf_get_last_ds(UKFObject *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.last_ds);
}

static int ukf_set_last_ds(UKFObject *self, PyObject *v, void *c) {
    double d;
    (void)c;
    if (v == NULL) {
        PyErr_SetString(PyExc_AttributeError, "last_ds cannot be deleted");
        return -1;
    }
    d = PyFloat_AsDouble(v);
    if (d == -1.0 && PyErr_Occurred()) return -1;
    if (nb_py_busy(self->busy, "filter")) return -1;
    self->st.last_ds = d;
    return 0;
}

static PyObject *ukf_get_use_depth(UKFObject *self, void *c) {
    (void)c;
    return PyBool_FromLong(self->st.use_depth);
}

static PyObject *ukf_get_settings(UKFObject *self, void *c) {
    (void)c;
    return settings_dict(&self->st.s);
}

static PyMethodDef ukf_methods[] = {
    {"station", (PyCFunction)ukf_station, METH_VARARGS,
     "station(ds, dt, inc, azi, sig_inc, sig_azi): add one station (TrajectoryUKF.station)."},
    {"update", (PyCFunction)ukf_station, METH_VARARGS, "update(ds, dt, inc, azi, sig_inc, sig_azi): station()."},
    {"batch", (PyCFunction)ukf_batch, METH_VARARGS,
     "batch(ds, dt, inc, azi, sig_inc, sig_azi) -> (x (n, 4), P (n, 4, 4)): one station per row, "
     "the state after each."},
    {"extrapolate", (PyCFunction)ukf_extrapolate, METH_VARARGS,
     "extrapolate(ds_since) -> (inc, azi): carried beyond the last station along the arc."},
    {"sigma_points", (PyCFunction)ukf_sigma_points, METH_NOARGS,
     "sigma_points() -> (pts (9, 4), cholesky): the state's sigma points, and whether the Cholesky "
     "factor gave them (False: the eigen-decomposition fallback)."},
    {"state", (PyCFunction)ukf_state, METH_NOARGS, "state() -> bytes: the raw nb_kf3_state."},
    {"restore", (PyCFunction)ukf_restore, METH_O, "restore(bytes): set the state saved by state()."},
    {"sizeof_state", (PyCFunction)ukf_sizeof_state, METH_NOARGS | METH_CLASS, "Bytes of nb_kf3_state."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef ukf_getset[] = {
    {"x", (getter)ukf_get_x, (setter)ukf_set_x, "(I_k, A_k, I_k-1, A_k-1), rad", NULL},
    {"P", (getter)ukf_get_P, (setter)ukf_set_P, "covariance (4, 4), rad^2", NULL},
    {"n_stations", (getter)ukf_get_n, (setter)ukf_set_n, "stations taken", NULL},
    {"last_ds", (getter)ukf_get_last_ds, (setter)ukf_set_last_ds, "arc length of the last interval", NULL},
    {"use_depth", (getter)ukf_get_use_depth, NULL, "arc length is depth (m), else time (s)", NULL},
    {"settings", (getter)ukf_get_settings, NULL, "the settings (a dict)", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject UKFType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._kf3.TrajectoryUKF",
    .tp_basicsize = sizeof(UKFObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "KF3, the trajectory UKF (nearbit.fusion.kf3.TrajectoryUKF), on its C state.",
    .tp_new = ukf_new,
    .tp_init = (initproc)ukf_init,
    .tp_methods = ukf_methods,
    .tp_getset = ukf_getset,
};

/* ================================================================== StationDriver */
typedef struct {
    PyObject_HEAD nb_stations_state st;
    int busy;
} DriverObject;

static PyObject *drv_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    DriverObject *self = (DriverObject *)type->tp_alloc(type, 0);
    (void)args;
    (void)kw;
    if (self != NULL) {
        nb_stations_init(&self->st, NULL);
        self->busy = 0;
    }
    return (PyObject *)self;
}

static int drv_init(DriverObject *self, PyObject *args, PyObject *kw) {
    nb_kf3_settings s = NB_KF3_SETTINGS_DEFAULT;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "|$ddddd:StationDriver", kw_drv, &s.station_spacing_m,
                                     &s.station_spacing_s, &s.curvature_sigma_deg_per_30m,
                                     &s.curvature_sigma_deg_per_s, &s.min_measurement_sigma_deg))
        return -1;
    if (nb_py_busy(self->busy, "filter")) return -1;
    nb_stations_init(&self->st, &s);
    return 0;
}

static PyObject *drv_update(DriverObject *self, PyObject *args) {
    double t, md, inc, azi, si, sa, oi, oa;
    if (!PyArg_ParseTuple(args, "dddddd:update", &t, &md, &inc, &azi, &si, &sa)) return NULL;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    nb_stations_step(&self->st, t, md, inc, azi, si, sa, &oi, &oa);
    return Py_BuildValue("(dd)", oi, oa);
}

static PyObject *drv_batch(DriverObject *self, PyObject *args) {
    PyObject *o[6], *oi = NULL, *oa = NULL, *shape;
    inbuf b[6];
    Py_buffer vi, va;
    static const char *names[6] = {"time", "md", "inc", "azi", "sig_inc", "sig_azi"};
    const double *in[6];
    double *out_i, *out_a;
    Py_ssize_t n = -1, k;
    int i;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "OOOOOO:batch", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5])) return NULL;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    for (i = 0; i < 6; ++i) {
        in[i] = NULL;
        if (i == 1 && o[i] == Py_None) continue; /* no depth: NaN in every row */
        if (in_get(o[i], &b[i], &n, names[i]) < 0 || b[i].view.ndim != 1) {
            if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "%s: expected a 1-D array", names[i]);
            goto done;
        }
        in[i] = (const double *)b[i].view.buf;
    }
    shape = Py_BuildValue("(n)", n);
    if (shape == NULL) goto done;
    oi = new_array(shape, &vi);
    if (oi == NULL) {
        Py_DECREF(shape);
        goto done;
    }
    oa = new_array(shape, &va);
    Py_DECREF(shape);
    if (oa == NULL) {
        PyBuffer_Release(&vi);
        goto done;
    }
    out_i = (double *)vi.buf;
    out_a = (double *)va.buf;
    self->busy = 1;
    Py_BEGIN_ALLOW_THREADS
    for (k = 0; k < n; ++k)
        nb_stations_step(&self->st, in[0][k], in[1] ? in[1][k] : NAN, in[2][k], in[3][k], in[4][k], in[5][k],
                         out_i + k, out_a + k);
    Py_END_ALLOW_THREADS
    self->busy = 0;
    PyBuffer_Release(&vi);
    PyBuffer_Release(&va);
done:
    for (i = 0; i < 6; ++i) in_release(&b[i]);
    if (PyErr_Occurred()) {
        Py_XDECREF(oi);
        Py_XDECREF(oa);
        return NULL;
    }
    return Py_BuildValue("(NN)", oi, oa);
}

static PyObject *filter_dict(const nb_kf3_state *u) {
    PyObject *x = array_of(u->x, 4, 0), *P = x ? array_of(&u->P[0][0], 4, 4) : NULL;
    if (P == NULL) {
        Py_XDECREF(x);
        return NULL;
    }
    return Py_BuildValue("{sNsNsisdsO}", "x", x, "P", P, "n_stations", (int)u->n_stations, "last_ds", u->last_ds,
                         "use_depth", u->use_depth ? Py_True : Py_False);
}

static PyObject *drv_filter_state(DriverObject *self, PyObject *arg) {
    const char *which = PyUnicode_Check(arg) ? PyUnicode_AsUTF8(arg) : NULL;
    if (which != NULL && strcmp(which, "depth") == 0) return filter_dict(&self->st.ukf_depth);
    if (which != NULL && strcmp(which, "time") == 0) return filter_dict(&self->st.ukf_time);
    if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "filter_state: 'depth' or 'time'");
    return NULL;
}

static PyObject *drv_state(DriverObject *self, PyObject *unused) {
    (void)unused;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    return PyBytes_FromStringAndSize((const char *)&self->st, (Py_ssize_t)sizeof(nb_stations_state));
}

static PyObject *drv_restore(DriverObject *self, PyObject *arg) {
    nb_stations_state tmp;
    PyObject *r;
    if (nb_py_busy(self->busy, "filter")) return NULL;
    r = restore_into(&tmp, sizeof tmp, arg, "StationDriver");
    if (r == NULL) return NULL;
    if (tmp.active < NB_STATIONS_NONE || tmp.active > NB_STATIONS_TIME || tmp.n < 0 || tmp.ukf_depth.use_depth != 1 ||
        tmp.ukf_time.use_depth != 0 || tmp.ukf_depth.n_stations < 0 || tmp.ukf_time.n_stations < 0) {
        Py_DECREF(r);
        PyErr_SetString(PyExc_ValueError, "StationDriver.restore: not a StationDriver state");
        return NULL;
    }
    self->st = tmp;
    return r;
}

NB_PY_SIZEOF(drv_sizeof_state, nb_stations_state)

static PyObject *drv_get_active(DriverObject *self, void *c) {
    (void)c;
    if (self->st.active == NB_STATIONS_DEPTH) return PyUnicode_FromString("depth");
    if (self->st.active == NB_STATIONS_TIME) return PyUnicode_FromString("time");
    Py_RETURN_NONE;
}

static PyObject *drv_get_n(DriverObject *self, void *c) {
    (void)c;
    return PyLong_FromLongLong((long long)self->st.n);
}

static PyObject *drv_get_sum(DriverObject *self, void *c) {
    (void)c;
    return array_of(self->st.sum, 3, 0);
}

static PyObject *drv_get_t_station(DriverObject *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.t_station);
}

static PyObject *drv_get_md_station(DriverObject *self, void *c) {
    (void)c;
    return PyFloat_FromDouble(self->st.md_station);
}

static PyObject *drv_get_sig(DriverObject *self, void *c) {
    (void)c;
    return Py_BuildValue("(dd)", self->st.sig_inc, self->st.sig_azi);
}

static PyObject *drv_get_settings(DriverObject *self, void *c) {
    (void)c;
    return settings_dict(&self->st.ukf_depth.s);
}

static PyMethodDef drv_methods[] = {
    {"update", (PyCFunction)drv_update, METH_VARARGS,
     "update(t, md, inc, azi, sig_inc, sig_azi) -> (inc, azi): one sample (StationDriver.update)."},
    {"batch", (PyCFunction)drv_batch, METH_VARARGS,
     "batch(time, md, inc, azi, sig_inc, sig_azi) -> (inc, azi): one row per sample (StationDriver.batch); "
     "md may be None."},
    {"filter_state", (PyCFunction)drv_filter_state, METH_O,
     "filter_state('depth' | 'time') -> dict(x, P, n_stations, last_ds, use_depth)."},
    {"state", (PyCFunction)drv_state, METH_NOARGS, "state() -> bytes: the raw nb_stations_state."},
    {"restore", (PyCFunction)drv_restore, METH_O, "restore(bytes): set the state saved by state()."},
    {"sizeof_state", (PyCFunction)drv_sizeof_state, METH_NOARGS | METH_CLASS, "Bytes of nb_stations_state."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef drv_getset[] = {
    {"active", (getter)drv_get_active, NULL, "None, 'depth' or 'time': the filter in use", NULL},
    {"n", (getter)drv_get_n, NULL, "samples since the last station", NULL},
    {"sum", (getter)drv_get_sum, NULL, "sum of their axis vectors", NULL},
    {"t_station", (getter)drv_get_t_station, NULL, "time of the last station (s)", NULL},
    {"md_station", (getter)drv_get_md_station, NULL, "depth of the last station (m)", NULL},
    {"sig", (getter)drv_get_sig, NULL, "the last finite sample's (sig_inc, sig_azi)", NULL},
    {"settings", (getter)drv_get_settings, NULL, "the settings (a dict)", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject DriverType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._kf3.StationDriver",
    .tp_basicsize = sizeof(DriverObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "KF3's station driver (nearbit.fusion.pipeline.StationDriver), on its C state.",
    .tp_new = drv_new,
    .tp_init = (initproc)drv_init,
    .tp_methods = drv_methods,
    .tp_getset = drv_getset,
};

/* ================================================================== module functions */
static PyObject *f_axis(PyObject *m, PyObject *args) {
    double inc, azi, t[3];
    (void)m;
    if (!PyArg_ParseTuple(args, "dd:axis", &inc, &azi)) return NULL;
    nb_kf3_axis(inc, azi, t);
    return array_of(t, 3, 0);
}

static PyObject *f_angles_of(PyObject *m, PyObject *arg) {
    double t[3], inc, azi;
    (void)m;
    if (read_fixed(arg, t, 3, "t") < 0) return NULL;
    nb_kf3_angles_of(t, &inc, &azi);
    return Py_BuildValue("(dd)", inc, azi);
}

static PyObject *f_dogleg(PyObject *m, PyObject *args) {
    PyObject *a, *b;
    double t0[3], t1[3];
    (void)m;
    if (!PyArg_ParseTuple(args, "OO:dogleg", &a, &b)) return NULL;
    if (read_fixed(a, t0, 3, "t0") < 0 || read_fixed(b, t1, 3, "t1") < 0) return NULL;
    return PyFloat_FromDouble(nb_kf3_dogleg(t0, t1));
}

static PyObject *f_ccs(PyObject *m, PyObject *args) {
    PyObject *a, *b;
    double tp[3], tc[3], ratio, out[3];
    (void)m;
    if (!PyArg_ParseTuple(args, "OOd:constant_curvature_step", &a, &b, &ratio)) return NULL;
    if (read_fixed(a, tp, 3, "t_prev") < 0 || read_fixed(b, tc, 3, "t_cur") < 0) return NULL;
    nb_kf3_constant_curvature_step(tp, tc, ratio, out);
    return array_of(out, 3, 0);
}

static PyObject *f_extrapolate_arc(PyObject *m, PyObject *args) {
    PyObject *o[3], *oi = NULL, *oa = NULL;
    inbuf b[3];
    double *ri, *ra;
    const double *x, *last, *since;
    Py_ssize_t n = -1, n4 = -1, k;
    (void)m;
    memset(b, 0, sizeof b);
    if (!PyArg_ParseTuple(args, "OOO:extrapolate_arc", &o[0], &o[1], &o[2])) return NULL;
    if (in_get(o[0], &b[0], &n4, "x") < 0) goto done;
    if (n4 % 4 != 0) {
        PyErr_SetString(PyExc_ValueError, "x: expected shape (n, 4)");
        goto done;
    }
    n = n4 / 4;
    if (in_get(o[1], &b[1], &n, "last_ds") < 0) goto done;
    if (in_get(o[2], &b[2], &n, "ds_since") < 0) goto done;
    x = (const double *)b[0].view.buf;
    last = (const double *)b[1].view.buf;
    since = (const double *)b[2].view.buf;
    {
        double *tmp = PyMem_Malloc((size_t)(2 * n + 1) * sizeof(double));
        if (tmp == NULL) {
            PyErr_NoMemory();
            goto done;
        }
        ri = tmp;
        ra = tmp + n;
        for (k = 0; k < n; ++k) nb_kf3_extrapolate_arc(x + 4 * k, last[k], since[k], ri + k, ra + k);
        oi = array_of(ri, n, 0);
        oa = oi ? array_of(ra, n, 0) : NULL;
        PyMem_Free(tmp);
    }
done:
    for (k = 0; k < 3; ++k) in_release(&b[k]);
    if (PyErr_Occurred()) {
        Py_XDECREF(oi);
        Py_XDECREF(oa);
        return NULL;
    }
    return Py_BuildValue("(NN)", oi, oa);
}

static PyMethodDef module_methods[] = {
    {"axis", f_axis, METH_VARARGS, "axis(inc, azi) -> unit axis vector (kf3.axis)."},
    {"angles_of", f_angles_of, METH_O, "angles_of(t) -> (inc, azi) (kf3.angles_of)."},
    {"dogleg", f_dogleg, METH_VARARGS, "dogleg(t0, t1) -> rad (kf3.dogleg)."},
    {"constant_curvature_step", f_ccs, METH_VARARGS,
     "constant_curvature_step(t_prev, t_cur, ratio) -> next axis (kf3.constant_curvature_step)."},
    {"extrapolate_arc", f_extrapolate_arc, METH_VARARGS,
     "extrapolate_arc(x (n, 4), last_ds (n,), ds_since (n,)) -> (inc, azi) (kf3.extrapolate_arc)."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_kf3",
                                       "KF3 (the trajectory UKF) and its station driver, compiled (nb_kf3.c).", -1,
                                       module_methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kf3(void) {
    PyObject *m;
    if (nb_py_numpy(&np_empty, &np_ascontig, "ascontiguousarray") < 0) return NULL;
    str_float64 = PyUnicode_InternFromString("float64");
    if (str_float64 == NULL) return NULL;
    if (PyType_Ready(&UKFType) < 0 || PyType_Ready(&DriverType) < 0) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    Py_INCREF(&UKFType);
    if (PyModule_AddObject(m, "TrajectoryUKF", (PyObject *)&UKFType) < 0) {
        Py_DECREF(&UKFType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&DriverType);
    if (PyModule_AddObject(m, "StationDriver", (PyObject *)&DriverType) < 0) {
        Py_DECREF(&DriverType);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "SIZEOF_REAL", (long)sizeof(nb_real)) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
