/*
 * nb_py.h: helpers shared by the CPython bindings of the compiled core (_m8.c, _prefilter.c,
 * _kf3.c, _angles.c, _chain.c, _smoother.c, _kf1.c). Static functions and macros only (each
 * binding is its own extension module): include after <Python.h>.
 *
 *   nb_py_is_native(view, code, itemsize): the buffer holds native items of the struct code
 *       ('d' float64, '?' bool, 'I' uint32, which also accepts 'L' where long is 4 bytes)
 *   nb_py_numpy(&empty, &convert, convert_name): numpy.empty and a converter
 *       (numpy.ascontiguousarray or numpy.asarray) at module init
 *   nb_py_state_bytes(st, size), nb_py_state_read(obj, st, size, type, of_state): the raw
 *       struct of an extension type as bytes / back from a bytes-like object (state() and
 *       restore(bytes)); NB_PY_SIZEOF(fn, T): a sizeof_state()-style function
 *   nb_py_busy(busy, what), nb_py_unready(ready, what), NB_PY_BUSY(self, rv, what),
 *       NB_PY_READY(self, rv, what): the guard while a batch runs without the GIL (self->busy)
 *       and for an object whose __init__ has not run (self->ready)
 */
#ifndef NB_PY_H
#define NB_PY_H

#include <string.h>

static int nb_py_is_native(const Py_buffer *v, char code, Py_ssize_t itemsize) {
    const char *f = v->format;
    if (v->itemsize != itemsize || f == NULL) return 0;
    if (f[0] == '@' || f[0] == '=') ++f;
#if PY_LITTLE_ENDIAN
    else if (f[0] == '<') ++f;
#else
    else if (f[0] == '>' || f[0] == '!') ++f;
#endif
    return (f[0] == code || (code == 'I' && itemsize == 4 && f[0] == 'L' && sizeof(long) == 4)) && f[1] == '\0';
}

/* numpy.empty into *empty and numpy.<convert_name> into *convert (new references) */
static int nb_py_numpy(PyObject **empty, PyObject **convert, const char *convert_name) {
    PyObject *np = PyImport_ImportModule("numpy");
    if (np == NULL) return -1;
    *empty = PyObject_GetAttrString(np, "empty");
    *convert = PyObject_GetAttrString(np, convert_name);
    Py_DECREF(np);
    return *empty == NULL || *convert == NULL ? -1 : 0;
}

static PyObject *nb_py_state_bytes(const void *st, size_t size) {
    return PyBytes_FromStringAndSize((const char *)st, (Py_ssize_t)size);
}

/* size bytes from obj into st; a wrong length: ValueError "<type>.restore: expected <size>
 * bytes[ of state], got <n>" */
static int nb_py_state_read(PyObject *obj, void *st, size_t size, const char *type, int of_state) {
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_SIMPLE) < 0) return -1;
    if ((size_t)v.len != size) {
        PyErr_Format(PyExc_ValueError, "%s.restore: expected %zu bytes%s, got %zd", type, size,
                     of_state ? " of state" : "", v.len);
        PyBuffer_Release(&v);
        return -1;
    }
    memcpy(st, v.buf, size);
    PyBuffer_Release(&v);
    return 0;
}

/* a static PyObject *fn(PyObject *, PyObject *) returning sizeof(T) */
#define NB_PY_SIZEOF(fn, T)                                  \
    static PyObject *fn(PyObject *unused1, PyObject *unused2) { \
        (void)unused1;                                       \
        (void)unused2;                                       \
        return PyLong_FromSize_t(sizeof(T));                 \
    }

static int nb_py_busy(int busy, const char *what) {
    if (busy) PyErr_Format(PyExc_RuntimeError, "the %s is running a batch in another thread", what);
    return busy;
}

static int nb_py_unready(int ready, const char *what) {
    if (!ready) PyErr_Format(PyExc_RuntimeError, "the %s was not initialised", what);
    return !ready;
}

#define NB_PY_BUSY(self, rv, what)                       \
    do {                                                 \
        if (nb_py_busy((self)->busy, what)) return rv;   \
    } while (0)

#define NB_PY_READY(self, rv, what)                         \
    do {                                                    \
        if (nb_py_busy((self)->busy, what) || nb_py_unready((self)->ready, what)) return rv; \
    } while (0)

#endif
