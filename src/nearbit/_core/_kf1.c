/*
 * _kf1.c: the thin CPython layer over nb_kf1 (C API + buffer protocol, no numpy headers).
 *
 * The Python AttitudeEKF object stays the one owner of the filter state: each call reads its
 * attributes (q, P, bias, _vib, the alignment accumulators, settings ``s``) into an
 * nb_kf1_state on the C stack, runs the core, and writes the state back as new arrays. So
 * update() and batch() may be mixed on one object, in either mode, and anything the caller
 * sets on the object (ekf.q = ..., a changed setting) is seen by the next call.
 *
 *   update(ekf, t, gyr, acc, mag, acc_raw, gap, mag_trusted) -> bool
 *   batch(ekf, time, gyr, acc, mag, acc_raw, gap, mag_trusted, reopen,
 *         q_out, p_out, status_out, vib_out) -> None
 *       all arrays C-contiguous; float64 except gap/mag_trusted/reopen (1-byte bool, or None)
 *       and status_out (int8); outputs are written only where an estimate exists, except
 *       status_out (every row). The loop runs without the GIL.
 *   sizeof_state(), sizeof_settings() -> int
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nb_py.h"
#include <stddef.h>
#include <string.h>

#include "nb_kf1.h"

#ifdef NB_SINGLE
#error "the binding reads and writes the state as double: it is the double build of the core"
#endif

static PyObject *np_empty, *np_ascontig, *str_float64;
static PyObject *shape3, *shape4, *shape77;
#define N_STATUS 5
static PyObject *status_str[N_STATUS];

/* attribute names (interned) */
enum {
    A_S, A_M_N, A_G, A_Q, A_BIAS, A_MAG_BIAS_Z, A_P, A_ALIGNED, A_STATUS, A_N_GATED, A_Q_REL,
    A_SUM_B, A_N_ALIGN, A_T0, A_T_FIRST, A_T_PREV, A_W_PREV, A_VIB, A_DT, A_DIP_ERROR,
    A_N_MAG_REJECTED, A_N_REACQUIRED, A_MAG_AVG, A_MAG_AVG_BZ, A_T_AXIAL_SINCE, A_T_MAG_BAD, A_T_QC_BAD, A_T_INNO_GOOD,
    A_SUM_GA, A_SUM_GGA, A_N_GA, A_HEADING_KNOWN, A_T_HEADING_SINCE, A_COUNT
};
static const char *attr_names[A_COUNT] = {
    "s", "m_n", "g", "q", "bias", "mag_bias_z", "P", "aligned", "status", "n_gated", "_q_rel",
    "_sum_b", "_n_align", "_t0", "_t_first", "_t_prev", "_w_prev", "_vib", "_dt",
    "dip_error", "n_mag_rejected", "n_reacquired", "_mag_avg", "_mag_avg_bz", "_t_axial_since", "_t_mag_bad", "_t_qc_bad", "_t_inno_good",
    "_sum_ga", "_sum_gga", "_n_ga", "heading_known", "_t_heading_since"};
static PyObject *attr[A_COUNT];

#define NB_KF1_NAME(f) #f,
static const char *setting_names[] = {NB_KF1_SETTINGS_FIELDS(NB_KF1_NAME)};
#define N_SETTINGS ((int)(sizeof setting_names / sizeof setting_names[0]))
static PyObject *setting_attr[N_SETTINGS];

/* ------------------------------------------------------------------ buffers */
/* Copy n doubles out of obj (any array-like; numpy.ascontiguousarray when not already a
 * C-contiguous float64 buffer). */
static int read_doubles(PyObject *obj, double *out, Py_ssize_t n, const char *what) {
    Py_buffer v;
    PyObject *arr;
    if (PyObject_GetBuffer(obj, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        if (nb_py_is_native(&v, 'd', 8) && v.len == n * 8) {
            memcpy(out, v.buf, (size_t)n * 8);
            PyBuffer_Release(&v);
            return 0;
        }
        PyBuffer_Release(&v);
    } else {
        PyErr_Clear();
    }
    arr = PyObject_CallFunctionObjArgs(np_ascontig, obj, str_float64, NULL);
    if (arr == NULL) return -1;
    if (PyObject_GetBuffer(arr, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        Py_DECREF(arr);
        return -1;
    }
    if (!nb_py_is_native(&v, 'd', 8) || v.len != n * 8) {
        PyBuffer_Release(&v);
        Py_DECREF(arr);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values", what, n);
        return -1;
    }
    memcpy(out, v.buf, (size_t)n * 8);
    PyBuffer_Release(&v);
    Py_DECREF(arr);
    return 0;
}

/* A missing attribute is an error (AttributeError), never a default: the object must be an
 * AttitudeEKF whose state is complete (its __init__ sets every field). */
static int get_double(PyObject *obj, PyObject *name, double *out) {
    PyObject *v = PyObject_GetAttr(obj, name);
    if (v == NULL) return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int get_array(PyObject *obj, int a, double *out, Py_ssize_t n) {
    int rc;
    PyObject *v = PyObject_GetAttr(obj, attr[a]);
    if (v == NULL) return -1;
    rc = read_doubles(v, out, n, attr_names[a]);
    Py_DECREF(v);
    return rc;
}

static int get_int64(PyObject *obj, int a, int64_t *out) {
    long long x;
    PyObject *v = PyObject_GetAttr(obj, attr[a]);
    if (v == NULL) return -1;
    x = PyLong_AsLongLong(v);
    Py_DECREF(v);
    if (x == -1 && PyErr_Occurred()) return -1;
    *out = (int64_t)x;
    return 0;
}

/* a new float64 array of the given shape holding src, set as obj.<name> */
static int set_array(PyObject *obj, int a, const double *src, Py_ssize_t n, PyObject *shape) {
    Py_buffer v;
    int rc;
    PyObject *arr = PyObject_CallOneArg(np_empty, shape);
    if (arr == NULL) return -1;
    if (PyObject_GetBuffer(arr, &v, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) {
        Py_DECREF(arr);
        return -1;
    }
    memcpy(v.buf, src, (size_t)n * 8);
    PyBuffer_Release(&v);
    rc = PyObject_SetAttr(obj, attr[a], arr);
    Py_DECREF(arr);
    return rc;
}

static int set_double(PyObject *obj, int a, double x) {
    int rc;
    PyObject *v = PyFloat_FromDouble(x);
    if (v == NULL) return -1;
    rc = PyObject_SetAttr(obj, attr[a], v);
    Py_DECREF(v);
    return rc;
}

static int set_int64(PyObject *obj, int a, int64_t x) {
    int rc;
    PyObject *v = PyLong_FromLongLong((long long)x);
    if (v == NULL) return -1;
    rc = PyObject_SetAttr(obj, attr[a], v);
    Py_DECREF(v);
    return rc;
}

/* ------------------------------------------------------------------ state <-> object */
#define NB_KF1_OFFSET(f) offsetof(nb_kf1_settings, f),
static const size_t setting_offset[] = {NB_KF1_SETTINGS_FIELDS(NB_KF1_OFFSET)};

static int load_state(PyObject *ekf, nb_kf1_state *st) {
    PyObject *s, *v;
    nb_kf1_settings set;
    int i, truth;
    s = PyObject_GetAttr(ekf, attr[A_S]);
    if (s == NULL) return -1;
    for (i = 0; i < N_SETTINGS; ++i) {
        v = PyObject_GetAttr(s, setting_attr[i]);
        if (v == NULL) {
            Py_DECREF(s);
            return -1;
        }
        double *field = (double *)((char *)&set + setting_offset[i]);
        *field = PyFloat_AsDouble(v);
        Py_DECREF(v);
        if (*field == -1.0 && PyErr_Occurred()) {
            Py_DECREF(s);
            return -1;
        }
    }
    Py_DECREF(s);
    nb_kf1_set_settings(st, &set); /* the filter's nb_real copy (the same values in this double build) */
    if (get_array(ekf, A_M_N, st->m_n, 3) < 0 || get_double(ekf, attr[A_G], &st->g) < 0 ||
        get_array(ekf, A_Q, st->q, 4) < 0 || get_array(ekf, A_BIAS, st->bias, 3) < 0 ||
        get_double(ekf, attr[A_MAG_BIAS_Z], &st->mag_bias_z) < 0 ||
        get_array(ekf, A_P, &st->P[0][0], NB_KF1_NX * NB_KF1_NX) < 0 ||
        get_int64(ekf, A_N_GATED, &st->n_gated) < 0 || get_array(ekf, A_Q_REL, st->q_rel, 4) < 0 ||
        get_array(ekf, A_SUM_B, st->sum_b, 3) < 0 ||
        get_int64(ekf, A_N_ALIGN, &st->n_align) < 0 || get_double(ekf, attr[A_T0], &st->t0) < 0 ||
        get_double(ekf, attr[A_T_FIRST], &st->t_first) < 0 ||
        get_double(ekf, attr[A_T_PREV], &st->t_prev) < 0 ||
        get_array(ekf, A_W_PREV, st->w_prev, 3) < 0 || get_array(ekf, A_VIB, st->vib, 3) < 0 ||
        get_double(ekf, attr[A_DT], &st->dt) < 0 ||
        get_double(ekf, attr[A_DIP_ERROR], &st->dip_error) < 0 ||
        get_int64(ekf, A_N_MAG_REJECTED, &st->n_mag_rejected) < 0 ||
        get_int64(ekf, A_N_REACQUIRED, &st->n_reacquired) < 0 || get_array(ekf, A_MAG_AVG, st->mag_avg, 3) < 0 ||
        get_double(ekf, attr[A_MAG_AVG_BZ], &st->mag_avg_bz) < 0 ||
        get_double(ekf, attr[A_T_AXIAL_SINCE], &st->t_axial_since) < 0 ||
        get_double(ekf, attr[A_T_MAG_BAD], &st->t_mag_bad) < 0 ||
        get_double(ekf, attr[A_T_QC_BAD], &st->t_qc_bad) < 0 ||
        get_double(ekf, attr[A_T_INNO_GOOD], &st->t_inno_good) < 0 ||
        get_array(ekf, A_SUM_GA, st->sum_ga, 3) < 0 || get_double(ekf, attr[A_SUM_GGA], &st->sum_gga) < 0 ||
        get_int64(ekf, A_N_GA, &st->n_ga) < 0 ||
        get_double(ekf, attr[A_T_HEADING_SINCE], &st->t_heading_since) < 0)
        return -1;
    v = PyObject_GetAttr(ekf, attr[A_HEADING_KNOWN]);
    if (v == NULL) return -1;
    truth = PyObject_IsTrue(v);
    Py_DECREF(v);
    if (truth < 0) return -1;
    st->heading_known = truth;
    v = PyObject_GetAttr(ekf, attr[A_ALIGNED]);
    if (v == NULL) return -1;
    truth = PyObject_IsTrue(v);
    Py_DECREF(v);
    if (truth < 0) return -1;
    st->aligned = truth;
    v = PyObject_GetAttr(ekf, attr[A_STATUS]);
    if (v == NULL) return -1;
    st->status = NB_KF1_WARM_UP;
    for (i = 0; i < N_STATUS; ++i)
        if (PyUnicode_Check(v) && PyUnicode_Compare(v, status_str[i]) == 0) st->status = i;
    Py_DECREF(v);
    return 0;
}

static int store_state(PyObject *ekf, const nb_kf1_state *st) {
    if (set_array(ekf, A_Q, st->q, 4, shape4) < 0 || set_array(ekf, A_BIAS, st->bias, 3, shape3) < 0 ||
        set_double(ekf, A_MAG_BIAS_Z, st->mag_bias_z) < 0 ||
        set_array(ekf, A_P, &st->P[0][0], NB_KF1_NX * NB_KF1_NX, shape77) < 0 ||
        PyObject_SetAttr(ekf, attr[A_ALIGNED], st->aligned ? Py_True : Py_False) < 0 ||
        PyObject_SetAttr(ekf, attr[A_STATUS], status_str[st->status]) < 0 ||
        set_int64(ekf, A_N_GATED, st->n_gated) < 0 || set_array(ekf, A_Q_REL, st->q_rel, 4, shape4) < 0 ||
        set_array(ekf, A_SUM_B, st->sum_b, 3, shape3) < 0 || set_int64(ekf, A_N_ALIGN, st->n_align) < 0 ||
        set_double(ekf, A_T0, st->t0) < 0 || set_double(ekf, A_T_FIRST, st->t_first) < 0 ||
        set_double(ekf, A_T_PREV, st->t_prev) < 0 || set_array(ekf, A_W_PREV, st->w_prev, 3, shape3) < 0 ||
        set_array(ekf, A_VIB, st->vib, 3, shape3) < 0 || set_double(ekf, A_DT, st->dt) < 0 ||
        set_double(ekf, A_DIP_ERROR, st->dip_error) < 0 || set_int64(ekf, A_N_MAG_REJECTED, st->n_mag_rejected) < 0 ||
        set_int64(ekf, A_N_REACQUIRED, st->n_reacquired) < 0 || set_array(ekf, A_MAG_AVG, st->mag_avg, 3, shape3) < 0 ||
        set_double(ekf, A_MAG_AVG_BZ, st->mag_avg_bz) < 0 || set_double(ekf, A_T_AXIAL_SINCE, st->t_axial_since) < 0 ||
        set_double(ekf, A_T_MAG_BAD, st->t_mag_bad) < 0 || set_double(ekf, A_T_QC_BAD, st->t_qc_bad) < 0 ||
        set_double(ekf, A_T_INNO_GOOD, st->t_inno_good) < 0 ||
        set_array(ekf, A_SUM_GA, st->sum_ga, 3, shape3) < 0 || set_double(ekf, A_SUM_GGA, st->sum_gga) < 0 ||
        set_int64(ekf, A_N_GA, st->n_ga) < 0 ||
        PyObject_SetAttr(ekf, attr[A_HEADING_KNOWN], st->heading_known ? Py_True : Py_False) < 0 ||
        set_double(ekf, A_T_HEADING_SINCE, st->t_heading_since) < 0)
        return -1;
    return 0;
}

/* ------------------------------------------------------------------ update */
static PyObject *kf1_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    nb_kf1_state st;
    double t, gyr[3], acc[3], mag[3], raw[3];
    int gap, trusted, have;
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "update(ekf, t, gyr, acc, mag, acc_raw, gap, mag_trusted)");
        return NULL;
    }
    t = PyFloat_AsDouble(args[1]);
    if (t == -1.0 && PyErr_Occurred()) return NULL;
    if (read_doubles(args[2], gyr, 3, "gyr") < 0 || read_doubles(args[3], acc, 3, "acc") < 0 ||
        read_doubles(args[4], mag, 3, "mag") < 0)
        return NULL;
    if (args[5] != Py_None && read_doubles(args[5], raw, 3, "acc_raw") < 0) return NULL;
    gap = PyObject_IsTrue(args[6]);
    trusted = PyObject_IsTrue(args[7]);
    if (gap < 0 || trusted < 0) return NULL;
    if (load_state(args[0], &st) < 0) return NULL;
    have = nb_kf1_update(&st, t, gyr, acc, mag, args[5] == Py_None ? NULL : raw, gap, trusted);
    if (store_state(args[0], &st) < 0) return NULL;
    return PyBool_FromLong(have);
}

/* ------------------------------------------------------------------ batch */
typedef struct {
    Py_buffer v;
    int held;
} buf_t;

static int get_buf(PyObject *obj, buf_t *b, Py_ssize_t nbytes, Py_ssize_t itemsize, int writable,
                   const char *what) {
    int flags = PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    b->held = 0;
    if (obj == Py_None) return 0;
    if (PyObject_GetBuffer(obj, &b->v, flags) < 0) return -1;
    b->held = 1;
    if (b->v.len != nbytes || b->v.itemsize != itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected a C-contiguous buffer of %zd bytes (items of %zd)",
                     what, nbytes, itemsize);
        return -1;
    }
    return 0;
}

static PyObject *kf1_batch(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    enum { TIME = 1, GYR, ACC, MAG, RAW, GAP, TRUST, REOPEN, QO, PO, SO, VO, NB };
    static const char *names[NB] = {"ekf", "time", "gyr", "acc", "mag", "acc_raw", "gap", "mag_trusted",
                                    "reopen", "q_out", "p_out", "status_out", "vib_out"};
    buf_t b[NB];
    nb_kf1_state st;
    Py_ssize_t n, k, i;
    int j, ok = 0;
    (void)self;
    if (nargs != NB) {
        PyErr_SetString(PyExc_TypeError, "batch(ekf, time, gyr, acc, mag, acc_raw, gap, mag_trusted, reopen, "
                                         "q_out, p_out, status_out, vib_out)");
        return NULL;
    }
    for (j = 0; j < NB; ++j) b[j].held = 0;
    if (args[TIME] == Py_None || args[QO] == Py_None || args[PO] == Py_None || args[SO] == Py_None ||
        args[VO] == Py_None || args[GYR] == Py_None || args[ACC] == Py_None || args[MAG] == Py_None) {
        PyErr_SetString(PyExc_TypeError, "batch: only acc_raw, gap, mag_trusted and reopen may be None");
        return NULL;
    }
    if (PyObject_GetBuffer(args[TIME], &b[TIME].v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    b[TIME].held = 1;
    if (!nb_py_is_native(&b[TIME].v, 'd', 8)) {
        PyErr_SetString(PyExc_ValueError, "batch: time must be C-contiguous float64");
        goto done;
    }
    n = b[TIME].v.len / 8;
    for (j = GYR; j < NB; ++j) {
        int w = j >= QO;
        Py_ssize_t nbytes, item;
        if (j == GAP || j == TRUST || j == REOPEN) { nbytes = n; item = 1; }
        else if (j == SO) { nbytes = n; item = 1; }
        else if (j == PO) { nbytes = n * 9 * 8; item = 8; }
        else if (j == QO) { nbytes = n * 4 * 8; item = 8; }
        else { nbytes = n * 3 * 8; item = 8; }
        if (get_buf(args[j], &b[j], nbytes, item, w, names[j]) < 0) goto done;
    }
    if (load_state(args[0], &st) < 0) goto done;
    Py_BEGIN_ALLOW_THREADS
    {
        const double *tm = (const double *)b[TIME].v.buf, *gy = (const double *)b[GYR].v.buf;
        const double *ac = (const double *)b[ACC].v.buf, *mg = (const double *)b[MAG].v.buf;
        const double *raw = b[RAW].held ? (const double *)b[RAW].v.buf : NULL;
        const unsigned char *gp = b[GAP].held ? (const unsigned char *)b[GAP].v.buf : NULL;
        const unsigned char *tr = b[TRUST].held ? (const unsigned char *)b[TRUST].v.buf : NULL;
        const unsigned char *ro = b[REOPEN].held ? (const unsigned char *)b[REOPEN].v.buf : NULL;
        double *qo = (double *)b[QO].v.buf, *po = (double *)b[PO].v.buf, *vo = (double *)b[VO].v.buf;
        signed char *so = (signed char *)b[SO].v.buf;
        for (k = 0; k < n; ++k) {
            int have;
            if (ro && ro[k]) nb_kf1_reopen(&st);
            have = nb_kf1_update(&st, tm[k], gy + 3 * k, ac + 3 * k, mg + 3 * k, raw ? raw + 3 * k : NULL,
                                 gp ? gp[k] != 0 : 0, tr ? tr[k] != 0 : 1);
            so[k] = (signed char)st.status;
            if (have) {
                for (i = 0; i < 4; ++i) qo[4 * k + i] = st.q[i];
                nb_kf1_attitude_covariance(&st, po + 9 * k);
                for (i = 0; i < 3; ++i) vo[3 * k + i] = st.vib[i];
            }
        }
    }
    Py_END_ALLOW_THREADS
    if (store_state(args[0], &st) < 0) goto done;
    ok = 1;
done:
    for (j = 0; j < NB; ++j)
        if (b[j].held) PyBuffer_Release(&b[j].v);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(kf1_sizeof_state, nb_kf1_state)

NB_PY_SIZEOF(kf1_sizeof_settings, nb_kf1_settings)

static PyMethodDef methods[] = {
    {"update", (PyCFunction)(void (*)(void))kf1_update, METH_FASTCALL,
     "update(ekf, t, gyr, acc, mag, acc_raw, gap, mag_trusted) -> bool: one sample through the C core, "
     "state read from and written back to the AttitudeEKF object."},
    {"batch", (PyCFunction)(void (*)(void))kf1_batch, METH_FASTCALL,
     "batch(ekf, time, gyr, acc, mag, acc_raw, gap, mag_trusted, reopen, q_out, p_out, status_out, vib_out)"
     ": the batch loop in C (outputs preallocated by the caller)."},
    {"sizeof_state", kf1_sizeof_state, METH_NOARGS, "sizeof(nb_kf1_state) in bytes."},
    {"sizeof_settings", kf1_sizeof_settings, METH_NOARGS, "sizeof(nb_kf1_settings) in bytes."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_kf1",
                                       "Compiled core of nearbit's KF1 attitude EKF (see nb_kf1.h).", -1,
                                       methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kf1(void) {
    PyObject *m;
    int i;
    if (nb_py_numpy(&np_empty, &np_ascontig, "ascontiguousarray") < 0) return NULL;
    str_float64 = PyUnicode_InternFromString("float64");
    shape3 = Py_BuildValue("(n)", (Py_ssize_t)3);
    shape4 = Py_BuildValue("(n)", (Py_ssize_t)4);
    shape77 = Py_BuildValue("(nn)", (Py_ssize_t)NB_KF1_NX, (Py_ssize_t)NB_KF1_NX);
    status_str[NB_KF1_WARM_UP] = PyUnicode_InternFromString("warm_up");
    status_str[NB_KF1_OK] = PyUnicode_InternFromString("ok");
    status_str[NB_KF1_PREDICTED] = PyUnicode_InternFromString("predicted");
    status_str[NB_KF1_MAG_DISTURBED] = PyUnicode_InternFromString("mag_disturbed");
    status_str[NB_KF1_NO_HEADING] = PyUnicode_InternFromString("no_heading");
    if (!str_float64 || !shape3 || !shape4 || !shape77 || !status_str[0] || !status_str[1] ||
        !status_str[2] || !status_str[3] || !status_str[4])
        return NULL;
    for (i = 0; i < A_COUNT; ++i)
        if ((attr[i] = PyUnicode_InternFromString(attr_names[i])) == NULL) return NULL;
    for (i = 0; i < N_SETTINGS; ++i)
        if ((setting_attr[i] = PyUnicode_InternFromString(setting_names[i])) == NULL) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    if (PyModule_AddIntConstant(m, "WARM_UP", NB_KF1_WARM_UP) < 0 || PyModule_AddIntConstant(m, "OK", NB_KF1_OK) < 0 ||
        PyModule_AddIntConstant(m, "PREDICTED", NB_KF1_PREDICTED) < 0 ||
        PyModule_AddIntConstant(m, "MAG_DISTURBED", NB_KF1_MAG_DISTURBED) < 0 ||
        PyModule_AddIntConstant(m, "NX", NB_KF1_NX) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
