/*
 * _chain.c: CPython binding of nb_chain, the whole real-time chain (PaperPipeline in C); C API +
 * buffer protocol, no numpy headers (numpy.asarray / numpy.empty are looked up at module init).
 *
 *   Chain(settings, reference, accel_offset_m=(0.0, 0.0), screen=True)
 *       settings: a nearbit.fusion.pipeline.PaperSettings (its fields and its sub-tables' fields
 *       read by name: a missing or an unknown field is an error, never a default; the string
 *       choices M8 method / radius and M2 form become the core's enums); reference: a
 *       ReferenceField (total_ut, dip_deg, declination_deg, gravity, dip_sigma_deg);
 *       screen: the api's NaN / gross-error screen inside the step.
 *     update(t, acc, mag, gyr, md=nan, flags=0) -> (time_s, *COLUMNS values, status)
 *     batch(time, acc, mag, gyr, md=None, flags=None) -> (cols (len(COLUMNS), n) float64,
 *           status (n,) uint32): fresh arrays, column k of the result is cols[k]
 *     state() -> bytes, restore(bytes), sizeof_state() (static)
 *   COLUMNS: the row's column names; STATUS_NAMES: the status bits' names (bit i: [i]);
 *   SINGLE: the core was compiled with NB_SINGLE (inputs and outputs stay float64).
 *
 * The object owns its nb_chain_state; update and batch run the same nb_chain_step, so they mix
 * and any chunking gives the same rows. The batch loop runs without the GIL (the object is
 * refused to other threads meanwhile).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nb_py.h"
#include <math.h>
#include <stddef.h>
#include <string.h>

#include "nb_chain.h"

static PyObject *np_asarray, *np_empty, *kw_float64, *kw_uint32, *kw_empty_u4;

#define NCOL 18
static const char *const col_names[NCOL] = {
    "inc_deg",       "azi_deg",       "gtf_deg",      "mtf_deg",         "md_m",           "inc_sigma_deg",
    "azi_sigma_deg", "gtf_sigma_deg", "mtf_sigma_deg", "inc_kf1_deg",    "azi_kf1_deg",    "gtf_kf1_deg",
    "rop_m_per_h",   "mag_offset_x_ut", "mag_offset_y_ut", "mag_scale_x", "mag_scale_y",   "mag_corrected"};

static void row_values(const nb_chain_row *r, double v[NCOL]) {
    int i;
    v[0] = (double)r->inc;
    v[1] = (double)r->azi;
    v[2] = (double)r->gtf;
    v[3] = (double)r->mtf;
    v[4] = (double)r->md;
    for (i = 0; i < 4; ++i) v[5 + i] = (double)r->sig[i];
    v[9] = (double)r->inc1;
    v[10] = (double)r->azi1;
    v[11] = (double)r->gtf1;
    v[12] = (double)r->rop;
    for (i = 0; i < 4; ++i) v[13 + i] = (double)r->corr[i];
    v[17] = (double)r->mag_corrected;
}

/* ------------------------------------------------------------------ settings */
enum { K_REAL, K_DOUBLE, K_INT, K_BOOL, K_OPT_REAL, K_OPT_DOUBLE, K_M8_METHOD, K_M8_RADIUS, K_M2_FORM, K_SKIP };

typedef struct {
    const char *name;
    int kind;
    size_t off;
    size_t off2; /* K_OPT_REAL: the int32 "have" flag */
} field_t;

#define F(name, kind, member) {name, kind, offsetof(nb_chain_settings, member), 0}
#define END {NULL, 0, 0, 0}

static const field_t t_magnetic[] = {
    F("method", K_M8_METHOD, m8.method), F("radius", K_M8_RADIUS, m8.radius),
    F("revs_per_fit", K_REAL, m8.revs_per_fit), F("min_rpm", K_REAL, m8.min_rpm),
    F("window_max", K_INT, m8.window_max), F("radius_tolerance", K_REAL, m8.radius_tolerance),
    F("max_residual_ut", K_REAL, m8.max_residual_ut), F("max_bz_change_ut", K_REAL, m8.max_bz_change_ut),
    F("smoothing_fits", K_INT, m8.smoothing_fits), F("dead_axis_ut", K_REAL, m8.dead_axis_ut), END};
/* offset_m: PaperPipeline takes the offset from its argument (here accel_offset_m) */
static const field_t t_rotation[] = {F("offset_m", K_SKIP, m3.offset_m),
                                     F("rate_tracker_tc_s", K_REAL, m3.rate_tracker_tc_s), END};
static const field_t t_assist[] = {F("form", K_M2_FORM, m2.form), F("gain", K_REAL, m2.gain),
                                   F("paper_min_ut", K_REAL, m2.paper_min_ut),
                                   F("gyro_step_weight", K_REAL, m2.gyro_step_weight), END};
#define NB_CHAIN_KF1(f) F(#f, K_DOUBLE, kf1.f),
static const field_t t_kf1[] = {NB_KF1_SETTINGS_FIELDS(NB_CHAIN_KF1) END};
static const field_t t_kf2[] = {
    {"accel_sigma_ms2", K_OPT_REAL, offsetof(nb_chain_settings, kf2.accel_sigma_ms2),
     offsetof(nb_chain_settings, kf2.have_accel_sigma)},
    F("jerk_sigma", K_REAL, kf2.jerk_sigma), F("max_rop_m_per_h", K_REAL, kf2.max_rop_m_per_h),
    F("rop_walk_m_per_h_per_sqrt_s", K_REAL, kf2.rop_walk_m_per_h_per_sqrt_s),
    F("start_md_m", K_REAL, kf2.start_md_m), F("accel_decay_s", K_REAL, kf2.accel_decay_s),
    F("rop_window_s", K_REAL, kf2.rop_window_s), END};
static const field_t t_kf3[] = {
    F("station_spacing_m", K_REAL, kf3.station_spacing_m), F("station_spacing_s", K_REAL, kf3.station_spacing_s),
    F("curvature_sigma_deg_per_30m", K_REAL, kf3.curvature_sigma_deg_per_30m),
    F("curvature_sigma_deg_per_s", K_REAL, kf3.curvature_sigma_deg_per_s),
    F("min_measurement_sigma_deg", K_REAL, kf3.min_measurement_sigma_deg), END};
static const field_t t_toolface[] = {F("vertical_inc_deg", K_REAL, toolface.vertical_inc_deg),
                                     F("along_field_deg", K_REAL, toolface.along_field_deg), END};
static const field_t t_top[] = {
    F("rest_rpm", K_DOUBLE, rest_rpm), F("rest_vibration_g", K_DOUBLE, rest_vibration_g),
    F("reopen_correction_ut", K_DOUBLE, reopen_correction_ut), F("use_kf3", K_BOOL, use_kf3),
    F("accel_bias_ms2", K_DOUBLE, accel_bias_ms2), F("mag_misalignment_deg", K_DOUBLE, mag_misalignment_deg), END};
static const field_t t_reference[] = {
    F("total_ut", K_DOUBLE, total_ut), F("dip_deg", K_DOUBLE, dip_deg),
    F("declination_deg", K_DOUBLE, declination_deg), F("gravity", K_DOUBLE, gravity),
    F("dip_sigma_deg", K_OPT_DOUBLE, dip_sigma_deg), END};

typedef struct {
    const char *name;
    const field_t *fields;
} table_t;

static const table_t sub_tables[] = {{"magnetic", t_magnetic}, {"rotation", t_rotation}, {"accel_assist", t_assist},
                                     {"kf1", t_kf1},           {"kf2", t_kf2},           {"kf3", t_kf3},
                                     {"toolface", t_toolface}, {NULL, NULL}};

static int choice(PyObject *v, const char *const *names, int n, const char *what, int32_t *out) {
    const char *s;
    int i;
    if (!PyUnicode_Check(v)) {
        PyErr_Format(PyExc_TypeError, "%s: expected a string", what);
        return -1;
    }
    s = PyUnicode_AsUTF8(v);
    if (s == NULL) return -1;
    for (i = 0; i < n; ++i)
        if (strcmp(s, names[i]) == 0) {
            *out = (int32_t)i;
            return 0;
        }
    PyErr_Format(PyExc_ValueError, "%s: unknown choice '%s'", what, s);
    return -1;
}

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

/* one field of obj into the settings */
static int read_field(PyObject *obj, const field_t *f, const char *where, nb_chain_settings *s) {
    static const char *const m8_methods[] = {"lsq", "minmax", "off"};
    static const char *const m8_radii[] = {"field", "mean"};
    static const char *const m2_forms[] = {"gyro", "rotation", "paper", "off"};
    char what[160];
    char *p = (char *)s + f->off;
    double x;
    int rc = 0;
    PyObject *v;
    PyOS_snprintf(what, sizeof what, "%s.%s", where, f->name);
    v = PyObject_GetAttrString(obj, f->name);
    if (v == NULL) {
        if (PyErr_ExceptionMatches(PyExc_AttributeError)) {
            PyErr_Clear();
            PyErr_Format(PyExc_AttributeError, "Chain: the settings have no field %s", what);
        }
        return -1;
    }
    switch (f->kind) {
    case K_SKIP: break;
    case K_REAL:
        if ((rc = number(v, &x, what)) == 0) *(nb_real *)p = (nb_real)x;
        break;
    case K_DOUBLE:
        if ((rc = number(v, &x, what)) == 0) *(double *)p = x;
        break;
    case K_INT: {
        PyObject *i;
        long n;
        if ((rc = number(v, &x, what)) != 0) break;
        i = PyNumber_Long(v); /* int(), as the reference takes it */
        if (i == NULL) {
            rc = -1;
            break;
        }
        n = PyLong_AsLong(i);
        Py_DECREF(i);
        if (n == -1 && PyErr_Occurred()) {
            rc = -1;
            break;
        }
        if (n < -2147483647L || n > 2147483647L) {
            PyErr_Format(PyExc_ValueError, "%s: out of range", what);
            rc = -1;
            break;
        }
        *(int32_t *)p = (int32_t)n;
        break;
    }
    case K_BOOL: {
        int b = PyObject_IsTrue(v);
        if (b < 0)
            rc = -1;
        else
            *(int32_t *)p = b;
        break;
    }
    case K_OPT_REAL:
        if (v == Py_None) {
            *(nb_real *)p = NB_R(0.0);
            *(int32_t *)((char *)s + f->off2) = 0;
        } else if ((rc = number(v, &x, what)) == 0) {
            *(nb_real *)p = (nb_real)x;
            *(int32_t *)((char *)s + f->off2) = 1;
        }
        break;
    case K_OPT_DOUBLE:
        if (v == Py_None)
            *(double *)p = NAN;
        else
            rc = number(v, (double *)p, what);
        break;
    case K_M8_METHOD: rc = choice(v, m8_methods, 3, what, (int32_t *)p); break;
    case K_M8_RADIUS: rc = choice(v, m8_radii, 2, what, (int32_t *)p); break;
    case K_M2_FORM: rc = choice(v, m2_forms, 4, what, (int32_t *)p); break;
    default: break;
    }
    Py_DECREF(v);
    return rc;
}

/* an object's dataclass fields (if it is one) must all be known: extra (unknown) is an error */
static int check_unknown(PyObject *obj, const field_t *fields, const table_t *subs, const char *where) {
    PyObject *df = PyObject_GetAttrString(obj, "__dataclass_fields__");
    PyObject *key, *val;
    Py_ssize_t pos = 0;
    if (df == NULL) {
        PyErr_Clear();
        return 0;
    }
    if (!PyDict_Check(df)) {
        Py_DECREF(df);
        return 0;
    }
    while (PyDict_Next(df, &pos, &key, &val)) {
        const char *k = PyUnicode_AsUTF8(key);
        const field_t *f;
        const table_t *t;
        int known = 0;
        if (k == NULL) {
            Py_DECREF(df);
            return -1;
        }
        for (f = fields; f->name; ++f)
            if (strcmp(f->name, k) == 0) known = 1;
        for (t = subs; t && t->name; ++t)
            if (strcmp(t->name, k) == 0) known = 1;
        if (!known) {
            PyErr_Format(PyExc_ValueError, "Chain: unknown setting %s.%s (the compiled chain does not know it)", where,
                         k);
            Py_DECREF(df);
            return -1;
        }
    }
    Py_DECREF(df);
    return 0;
}

static int read_table(PyObject *obj, const field_t *fields, const table_t *subs, const char *where,
                      nb_chain_settings *s) {
    const field_t *f;
    if (check_unknown(obj, fields, subs, where) < 0) return -1;
    for (f = fields; f->name; ++f)
        if (read_field(obj, f, where, s) < 0) return -1;
    return 0;
}

static int read_settings(PyObject *settings, PyObject *reference, nb_chain_settings *s) {
    const table_t *t;
    if (read_table(settings, t_top, sub_tables, "settings", s) < 0) return -1;
    for (t = sub_tables; t->name; ++t) {
        char where[64];
        int rc;
        PyObject *sub = PyObject_GetAttrString(settings, t->name);
        if (sub == NULL) {
            if (PyErr_ExceptionMatches(PyExc_AttributeError)) {
                PyErr_Clear();
                PyErr_Format(PyExc_AttributeError, "Chain: the settings have no table '%s'", t->name);
            }
            return -1;
        }
        PyOS_snprintf(where, sizeof where, "settings.%s", t->name);
        rc = read_table(sub, t->fields, NULL, where, s);
        Py_DECREF(sub);
        if (rc < 0) return -1;
    }
    if (read_table(reference, t_reference, NULL, "reference", s) < 0) return -1;
    if (!nb_m2_settings_valid(&s->m2)) {
        PyErr_SetString(PyExc_ValueError, "accelerometer assist gain must be in (0, 1]");
        return -1;
    }
    if (!(s->total_ut > 0.0) || !isfinite(s->dip_deg) || !isfinite(s->gravity) || !(s->gravity > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "Chain: the reference needs a total field > 0, a dip and gravity > 0");
        return -1;
    }
    return 0;
}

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

/* obj as a C-contiguous float64 (u32: uint32) array of n rows of cols (0: 1-D) */
static int buf_in(PyObject *obj, int u32, Py_ssize_t n, int cols, buf_t *b, const char *what) {
    PyObject *args = PyTuple_Pack(1, obj);
    int ok;
    b->arr = NULL;
    b->held = 0;
    if (args == NULL) return -1;
    b->arr = PyObject_Call(np_asarray, args, u32 ? kw_uint32 : kw_float64);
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
    if (!(u32 ? nb_py_is_native(&b->v, 'I', 4) : nb_py_is_native(&b->v, 'd', 8))) {
        PyErr_Format(PyExc_ValueError, "%s: unexpected element type", what);
        buf_release(b);
        return -1;
    }
    if (n < 0) return 0; /* any 1-D length (the time) */
    ok = cols == 0 ? (b->v.ndim == 1 && b->v.shape[0] == n)
                   : (b->v.ndim == 2 && b->v.shape[0] == n && b->v.shape[1] == cols);
    if (!ok && !(n == 0 && b->v.len == 0)) {
        if (cols == 0)
            PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd,)", what, n);
        else
            PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd, %d)", what, n, cols);
        buf_release(b);
        return -1;
    }
    return 0;
}

static int buf_out(buf_t *b, PyObject *shape, PyObject *kw) {
    b->arr = NULL;
    b->held = 0;
    if (shape == NULL) return -1;
    b->arr = PyObject_Call(np_empty, shape, kw);
    Py_DECREF(shape);
    if (b->arr == NULL) return -1;
    if (PyObject_GetBuffer(b->arr, &b->v, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0) {
        Py_CLEAR(b->arr);
        return -1;
    }
    b->held = 1;
    return 0;
}

/* three numbers: a float64 buffer of 3, or a sequence of 3 numbers */
static int read3(PyObject *obj, nb_real out[3], const char *what) {
    Py_buffer v;
    int i;
    if (PyTuple_Check(obj) || PyList_Check(obj)) {
        if (PySequence_Fast_GET_SIZE(obj) != 3) goto bad;
        for (i = 0; i < 3; ++i) {
            double x = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(obj, i));
            if (x == -1.0 && PyErr_Occurred()) return -1;
            out[i] = (nb_real)x;
        }
        return 0;
    }
    if (PyObject_GetBuffer(obj, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        if (nb_py_is_native(&v, 'd', 8) && v.len == 24) {
            const double *d = (const double *)v.buf;
            for (i = 0; i < 3; ++i) out[i] = (nb_real)d[i];
            PyBuffer_Release(&v);
            return 0;
        }
        PyBuffer_Release(&v);
    } else {
        PyErr_Clear();
    }
    {
        PyObject *seq = PySequence_Fast(obj, "");
        if (seq == NULL) {
            PyErr_Clear();
            goto bad;
        }
        if (PySequence_Fast_GET_SIZE(seq) != 3) {
            Py_DECREF(seq);
            goto bad;
        }
        for (i = 0; i < 3; ++i) {
            double x = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
            if (x == -1.0 && PyErr_Occurred()) {
                Py_DECREF(seq);
                return -1;
            }
            out[i] = (nb_real)x;
        }
        Py_DECREF(seq);
        return 0;
    }
bad:
    PyErr_Format(PyExc_ValueError, "%s: expected 3 numbers", what);
    return -1;
}

/* ------------------------------------------------------------------ the Chain type */
typedef struct {
    PyObject_HEAD
    nb_chain_state st;
    int busy;
    int ready;
} ChainObject;

static int chain_init(ChainObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"settings", "reference", "accel_offset_m", "screen", NULL};
    nb_chain_settings s = NB_CHAIN_SETTINGS_DEFAULT;
    PyObject *settings, *reference, *offset = NULL, *seq;
    int screen = 1, i;
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "the chain is running a batch in another thread");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OO|Op:Chain", kwlist, &settings, &reference, &offset, &screen))
        return -1;
    if (read_settings(settings, reference, &s) < 0) return -1;
    s.screen = screen;
    if (offset && offset != Py_None) {
        seq = PySequence_Fast(offset, "accel_offset_m: expected (rx, ry)");
        if (seq == NULL) return -1;
        if (PySequence_Fast_GET_SIZE(seq) != 2) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "accel_offset_m: expected (rx, ry)");
            return -1;
        }
        for (i = 0; i < 2; ++i)
            if (number(PySequence_Fast_GET_ITEM(seq, i), &s.accel_offset_m[i], "accel_offset_m") < 0) {
                Py_DECREF(seq);
                return -1;
            }
        Py_DECREF(seq);
    }
    nb_chain_init(&self->st, &s);
    self->ready = 1;
    return 0;
}

static PyObject *row_tuple(const nb_chain_row *r) {
    double v[NCOL];
    PyObject *t = PyTuple_New(NCOL + 2), *x;
    int i;
    if (t == NULL) return NULL;
    row_values(r, v);
    x = PyFloat_FromDouble(r->t);
    if (x == NULL) goto fail;
    PyTuple_SET_ITEM(t, 0, x);
    for (i = 0; i < NCOL; ++i) {
        x = PyFloat_FromDouble(v[i]);
        if (x == NULL) goto fail;
        PyTuple_SET_ITEM(t, i + 1, x);
    }
    x = PyLong_FromUnsignedLong(r->status);
    if (x == NULL) goto fail;
    PyTuple_SET_ITEM(t, NCOL + 1, x);
    return t;
fail:
    Py_DECREF(t);
    return NULL;
}

static PyObject *chain_update(ChainObject *self, PyObject *const *args, Py_ssize_t nargs) {
    nb_chain_sample in;
    nb_chain_row row;
    double t, md = NAN;
    unsigned long fl = 0;
    NB_PY_READY(self, NULL, "chain");
    if (nargs < 4 || nargs > 6) {
        PyErr_SetString(PyExc_TypeError, "update(t, acc, mag, gyr, md=nan, flags=0)");
        return NULL;
    }
    t = PyFloat_AsDouble(args[0]);
    if (t == -1.0 && PyErr_Occurred()) return NULL;
    if (read3(args[1], in.acc, "acc") < 0 || read3(args[2], in.mag, "mag") < 0 || read3(args[3], in.gyr, "gyr") < 0)
        return NULL;
    if (nargs > 4 && args[4] != Py_None) {
        md = PyFloat_AsDouble(args[4]);
        if (md == -1.0 && PyErr_Occurred()) return NULL;
    }
    if (nargs > 5) {
        fl = PyLong_AsUnsignedLongMask(args[5]);
        if (fl == (unsigned long)-1 && PyErr_Occurred()) return NULL;
    }
    in.t = t;
    in.md = (nb_real)md;
    in.flags = (uint32_t)fl;
    nb_chain_step(&self->st, &in, &row);
    return row_tuple(&row);
}

static PyObject *chain_batch(ChainObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"time", "acc", "mag", "gyr", "md", "flags", NULL};
    PyObject *o_t, *o_acc, *o_mag, *o_gyr, *o_md = Py_None, *o_fl = Py_None, *res = NULL;
    buf_t bt, ba, bm, bg, bd, bf, bc, bs;
    Py_ssize_t n, k;
    int have_md = 0, have_fl = 0;
    NB_PY_READY(self, NULL, "chain");
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOO|OO:batch", kwlist, &o_t, &o_acc, &o_mag, &o_gyr, &o_md,
                                     &o_fl))
        return NULL;
    memset(&ba, 0, sizeof ba);
    bm = bg = bd = bf = bc = bs = ba;
    if (buf_in(o_t, 0, -1, 0, &bt, "time") < 0) return NULL;
    if (bt.v.ndim != 1) {
        PyErr_SetString(PyExc_ValueError, "time: expected a 1-D array");
        goto done;
    }
    n = bt.v.shape[0];
    if (buf_in(o_acc, 0, n, 3, &ba, "acc") < 0 || buf_in(o_mag, 0, n, 3, &bm, "mag") < 0 ||
        buf_in(o_gyr, 0, n, 3, &bg, "gyr") < 0)
        goto done;
    if (o_md != Py_None) {
        if (buf_in(o_md, 0, n, 0, &bd, "md") < 0) goto done;
        have_md = 1;
    }
    if (o_fl != Py_None) {
        if (buf_in(o_fl, 1, n, 0, &bf, "flags") < 0) goto done;
        have_fl = 1;
    }
    if (buf_out(&bc, Py_BuildValue("((nn))", (Py_ssize_t)NCOL, n), NULL) < 0 ||
        buf_out(&bs, Py_BuildValue("((n))", n), kw_empty_u4) < 0)
        goto done;
    {
        const double *t = (const double *)bt.v.buf, *acc = (const double *)ba.v.buf, *mag = (const double *)bm.v.buf,
                     *gyr = (const double *)bg.v.buf, *md = have_md ? (const double *)bd.v.buf : NULL;
        const uint32_t *fl = have_fl ? (const uint32_t *)bf.v.buf : NULL;
        double *cols = (double *)bc.v.buf;
        uint32_t *status = (uint32_t *)bs.v.buf;
        self->busy = 1;
        Py_BEGIN_ALLOW_THREADS
        for (k = 0; k < n; ++k) {
            nb_chain_sample in;
            nb_chain_row row;
            double v[NCOL];
            int i;
            in.t = t[k];
            for (i = 0; i < 3; ++i) {
                in.acc[i] = (nb_real)acc[3 * k + i];
                in.mag[i] = (nb_real)mag[3 * k + i];
                in.gyr[i] = (nb_real)gyr[3 * k + i];
            }
            in.md = md ? (nb_real)md[k] : NB_NAN;
            in.flags = fl ? fl[k] : 0u;
            nb_chain_step(&self->st, &in, &row);
            row_values(&row, v);
            for (i = 0; i < NCOL; ++i) cols[(Py_ssize_t)i * n + k] = v[i];
            status[k] = row.status;
        }
        Py_END_ALLOW_THREADS
        self->busy = 0;
    }
    res = Py_BuildValue("(OO)", bc.arr, bs.arr);
done:
    buf_release(&bt);
    buf_release(&ba);
    buf_release(&bm);
    buf_release(&bg);
    buf_release(&bd);
    buf_release(&bf);
    buf_release(&bc);
    buf_release(&bs);
    return res;
}

static PyObject *chain_state(ChainObject *self, PyObject *unused) {
    (void)unused;
    NB_PY_READY(self, NULL, "chain");
    return nb_py_state_bytes(&self->st, sizeof self->st);
}

static PyObject *chain_restore(ChainObject *self, PyObject *obj) {
    NB_PY_READY(self, NULL, "chain");
    if (nb_py_state_read(obj, &self->st, sizeof self->st, "Chain", 1) < 0) return NULL;
    Py_RETURN_NONE;
}

NB_PY_SIZEOF(chain_sizeof_state, nb_chain_state)

static PyMethodDef chain_methods[] = {
    {"update", (PyCFunction)(void (*)(void))chain_update, METH_FASTCALL,
     "update(t, acc, mag, gyr, md=nan, flags=0) -> (time_s, *COLUMNS, status): one sample"},
    {"batch", (PyCFunction)(void (*)(void))chain_batch, METH_VARARGS | METH_KEYWORDS,
     "batch(time, acc, mag, gyr, md=None, flags=None) -> (cols (len(COLUMNS), n), status (n,) uint32)"},
    {"state", (PyCFunction)chain_state, METH_NOARGS, "state() -> bytes: the raw nb_chain_state"},
    {"restore", (PyCFunction)chain_restore, METH_O, "restore(bytes): set the raw nb_chain_state"},
    {"sizeof_state", (PyCFunction)chain_sizeof_state, METH_NOARGS | METH_STATIC, "bytes of nb_chain_state"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject ChainType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "nearbit._core._chain.Chain",
    .tp_basicsize = sizeof(ChainObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "The whole real-time chain in C (nb_chain): Chain(settings, reference, accel_offset_m=(0, 0), "
              "screen=True)",
    .tp_methods = chain_methods,
    .tp_init = (initproc)chain_init,
    .tp_new = PyType_GenericNew,
};

NB_PY_SIZEOF(mod_sizeof_state, nb_chain_state)

NB_PY_SIZEOF(mod_sizeof_settings, nb_chain_settings)

static PyMethodDef module_methods[] = {
    {"sizeof_state", mod_sizeof_state, METH_NOARGS, "bytes of nb_chain_state"},
    {"sizeof_settings", mod_sizeof_settings, METH_NOARGS, "bytes of nb_chain_settings"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_chain", "nearbit's real-time chain in C (nb_chain)",
                                       -1, module_methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__chain(void) {
    PyObject *m, *np, *cols, *names;
    int i;
    if (PyType_Ready(&ChainType) < 0) return NULL;
    np = PyImport_ImportModule("numpy");
    if (np == NULL) return NULL;
    np_asarray = PyObject_GetAttrString(np, "ascontiguousarray");
    np_empty = PyObject_GetAttrString(np, "empty");
    kw_float64 = Py_BuildValue("{s:s}", "dtype", "float64");
    kw_uint32 = Py_BuildValue("{s:s}", "dtype", "uint32");
    kw_empty_u4 = Py_BuildValue("{s:s}", "dtype", "uint32");
    Py_DECREF(np);
    if (!np_asarray || !np_empty || !kw_float64 || !kw_uint32 || !kw_empty_u4) return NULL;
    m = PyModule_Create(&moduledef);
    if (m == NULL) return NULL;
    cols = PyTuple_New(NCOL);
    names = PyTuple_New(NB_CHAIN_NSTATUS);
    if (cols == NULL || names == NULL) return NULL;
    for (i = 0; i < NCOL; ++i) PyTuple_SET_ITEM(cols, i, PyUnicode_FromString(col_names[i]));
    for (i = 0; i < NB_CHAIN_NSTATUS; ++i) PyTuple_SET_ITEM(names, i, PyUnicode_FromString(nb_chain_status_name(i)));
    Py_INCREF(&ChainType);
    if (PyModule_AddObject(m, "Chain", (PyObject *)&ChainType) < 0 || PyModule_AddObject(m, "COLUMNS", cols) < 0 ||
        PyModule_AddObject(m, "STATUS_NAMES", names) < 0)
        return NULL;
#ifdef NB_SINGLE
    PyModule_AddIntConstant(m, "SINGLE", 1);
#else
    PyModule_AddIntConstant(m, "SINGLE", 0);
#endif
    return m;
}
