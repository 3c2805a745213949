/* bhm_nodes.core._fast_tracker: a thread-safe holder of one tracker's state for C callers.
 *
 * It computes nothing itself. The ordinary sample of SocTracker is the compiled function
 * `bhm_nodes.core.tracker_kernel.ordinary` (numba, the one implementation), whose C address
 * the holder takes; the holder keeps the model's parameter vector, the tracker spec, the state
 * and the last result, and a lock, so that the estimator's C sample loop (another extension,
 * through the capsule of fast_tracker_api.h) and the Python tracker can share them:
 *
 *   core = FastTracker(address, params, spec, n_states)
 *   core.load(x, p, last_t, last_v, last_i, mean_current, nis)    # active from here
 *   core.step(t, v, i) -> (soc, soc_std, x, p, v_pred, innovation, innovation_std) or None
 *   core.dump() -> (x, p, last_t, last_v, last_i, mean_current, nis)   # inactive from here
 *
 * The vector layouts are those of tracker_kernel.py. `step` through the capsule needs no GIL.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#include "fast_tracker_api.h"

#define MAXN BHM_FAST_MAX_STATES
#define STATE_HEADER 7
#define OUT_HEADER 5

typedef int (*ordinary_fn)(const double *p, int p_len, const double *spec, int spec_len,
                           double *st, int st_len, double t, double v, double i, double soc_lo,
                           double soc_hi, double *out, int out_len);

typedef struct {
  PyObject_HEAD
  PyThread_type_lock lock;
  int ready;
  int n;
  ordinary_fn fn;
  double *params, *spec;
  int n_params, n_spec;
  double st[STATE_HEADER + MAXN + MAXN * MAXN];
  double out[OUT_HEADER + MAXN + MAXN * MAXN];
  int active;
  int has_last;
  bhm_fast_result last;
  double last_result_t, last_result_v, last_result_i;
} FastTracker;

static int st_len(const FastTracker *m) { return STATE_HEADER + m->n + m->n * m->n; }
static int out_len(const FastTracker *m) { return OUT_HEADER + m->n + m->n * m->n; }

/* One sample with the lock held; 0 = declined (nothing changed). */
static int step_locked(FastTracker *m, double t, double v, double i, double soc_lo,
                       double soc_hi, bhm_fast_result *res) {
  if (!m->active) return 0;
  if (!m->fn(m->params, m->n_params, m->spec, m->n_spec, m->st, st_len(m), t, v, i, soc_lo,
             soc_hi, m->out, out_len(m)))
    return 0;
  const int n = m->n;
  bhm_fast_result *r = &m->last;
  r->n = n;
  r->soc = m->out[0];
  r->soc_std = m->out[1];
  r->voltage_pred_v = m->out[2];
  r->innovation_v = m->out[3];
  r->innovation_std_v = m->out[4];
  memcpy(r->x, m->out + OUT_HEADER, sizeof(double) * (size_t)n);
  memcpy(r->p, m->out + OUT_HEADER + n, sizeof(double) * (size_t)(n * n));
  m->last_result_t = t;
  m->last_result_v = v;
  m->last_result_i = i;
  m->has_last = 1;
  if (res) *res = *r;
  return 1;
}

static int api_step(PyObject *core, double t, double v, double i, double soc_lo, double soc_hi,
                    bhm_fast_result *out) {
  FastTracker *m = (FastTracker *)core;
  if (!m->ready) return 0;
  PyThread_acquire_lock(m->lock, WAIT_LOCK);
  int done = step_locked(m, t, v, i, soc_lo, soc_hi, out);
  PyThread_release_lock(m->lock);
  return done;
}

/* --- Python ------------------------------------------------------------------------------------ */

/* The floats of a sequence into a new array (PyMem); -1 with an exception set. */
static int doubles(PyObject *seq, const char *what, double **out, int *n) {
  PyObject *fast = PySequence_Fast(seq, what);
  if (!fast) return -1;
  Py_ssize_t size = PySequence_Fast_GET_SIZE(fast);
  double *values = PyMem_Calloc(size ? (size_t)size : 1, sizeof(double));
  if (!values) {
    Py_DECREF(fast);
    PyErr_NoMemory();
    return -1;
  }
  for (Py_ssize_t k = 0; k < size; ++k) {
    values[k] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, k));
    if (values[k] == -1.0 && PyErr_Occurred()) {
      Py_DECREF(fast);
      PyMem_Free(values);
      return -1;
    }
  }
  Py_DECREF(fast);
  *out = values;
  *n = (int)size;
  return 0;
}

/* A fixed number of floats of a sequence into `out`. */
static int fixed_doubles(PyObject *seq, const char *what, double *out, int n) {
  double *values;
  int size;
  if (doubles(seq, what, &values, &size)) return -1;
  if (size != n) {
    PyMem_Free(values);
    PyErr_Format(PyExc_ValueError, "%s: expected %d values, got %d", what, n, size);
    return -1;
  }
  memcpy(out, values, sizeof(double) * (size_t)n);
  PyMem_Free(values);
  return 0;
}

static int FastTracker_init(FastTracker *self, PyObject *args, PyObject *kwds) {
  static char *keywords[] = {"address", "params", "spec", "n_states", NULL};
  unsigned long long address;
  PyObject *params, *spec;
  int n;
  if (self->ready) {
    PyErr_SetString(PyExc_RuntimeError, "FastTracker is initialized once only");
    return -1;
  }
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "KOOi", keywords, &address, &params, &spec, &n))
    return -1;
  if (n < 1 || n > MAXN) {
    PyErr_Format(PyExc_ValueError, "n_states must be in 1..%d, got %d", MAXN, n);
    return -1;
  }
  if (!address) {
    PyErr_SetString(PyExc_ValueError, "address must be the C address of the tracker step");
    return -1;
  }
  if (doubles(params, "params", &self->params, &self->n_params)) return -1;
  if (doubles(spec, "spec", &self->spec, &self->n_spec)) return -1;
  self->fn = (ordinary_fn)(uintptr_t)address;
  self->n = n;
  self->lock = PyThread_allocate_lock();
  if (!self->lock) {
    PyErr_NoMemory();
    return -1;
  }
  self->ready = 1;
  return 0;
}

static void FastTracker_dealloc(FastTracker *self) {
  if (self->lock) PyThread_free_lock(self->lock);
  PyMem_Free(self->params);
  PyMem_Free(self->spec);
  Py_TYPE(self)->tp_free((PyObject *)self);
}

static int check_ready(FastTracker *self) {
  if (self->ready) return 0;
  PyErr_SetString(PyExc_RuntimeError, "FastTracker is not initialized");
  return -1;
}

static PyObject *floats_tuple(const double *v, int n) {
  PyObject *t = PyTuple_New(n);
  if (!t) return NULL;
  for (int k = 0; k < n; ++k) {
    PyObject *f = PyFloat_FromDouble(v[k]);
    if (!f) {
      Py_DECREF(t);
      return NULL;
    }
    PyTuple_SET_ITEM(t, k, f);
  }
  return t;
}

static PyObject *rows_tuple(const double *p, int n) {
  PyObject *t = PyTuple_New(n);
  if (!t) return NULL;
  for (int r = 0; r < n; ++r) {
    PyObject *row = floats_tuple(p + r * n, n);
    if (!row) {
      Py_DECREF(t);
      return NULL;
    }
    PyTuple_SET_ITEM(t, r, row);
  }
  return t;
}

static PyObject *result_tuple(const bhm_fast_result *res) {
  PyObject *x = floats_tuple(res->x, res->n);
  PyObject *p = x ? rows_tuple(res->p, res->n) : NULL;
  if (!p) {
    Py_XDECREF(x);
    return NULL;
  }
  return Py_BuildValue("(ddNNddd)", res->soc, res->soc_std, x, p, res->voltage_pred_v,
                       res->innovation_v, res->innovation_std_v);
}

static PyObject *FastTracker_step(FastTracker *self, PyObject *args) {
  double t, v, i;
  if (check_ready(self) || !PyArg_ParseTuple(args, "ddd", &t, &v, &i)) return NULL;
  bhm_fast_result res;
  if (!api_step((PyObject *)self, t, v, i, -INFINITY, INFINITY, &res)) Py_RETURN_NONE;
  return result_tuple(&res);
}

static PyObject *FastTracker_load(FastTracker *self, PyObject *args) {
  PyObject *xs, *ps;
  double last_t, last_v, last_i, mean_current, nis;
  if (check_ready(self) || !PyArg_ParseTuple(args, "OOddddd", &xs, &ps, &last_t, &last_v,
                                             &last_i, &mean_current, &nis))
    return NULL;
  const int n = self->n;
  double x[MAXN], p[MAXN * MAXN];
  if (fixed_doubles(xs, "x", x, n)) return NULL;
  Py_ssize_t rows = PySequence_Size(ps);
  if (rows < 0) return NULL;
  if (rows != n) return PyErr_Format(PyExc_ValueError, "p: expected %d rows, got %zd", n, rows);
  for (int r = 0; r < n; ++r) {
    PyObject *row = PySequence_GetItem(ps, r);
    int bad = !row || fixed_doubles(row, "p row", p + r * n, n);
    Py_XDECREF(row);
    if (bad) return NULL;
  }
  PyThread_acquire_lock(self->lock, WAIT_LOCK);
  double *st = self->st;
  st[0] = 1.0;
  st[1] = last_t;
  st[2] = last_v;
  st[3] = last_i;
  st[4] = mean_current;
  st[5] = nis;
  memcpy(st + STATE_HEADER, x, sizeof(double) * (size_t)n);
  memcpy(st + STATE_HEADER + n, p, sizeof(double) * (size_t)(n * n));
  self->active = 1;
  PyThread_release_lock(self->lock);
  Py_RETURN_NONE;
}

static PyObject *FastTracker_dump(FastTracker *self, PyObject *Py_UNUSED(ignored)) {
  if (check_ready(self)) return NULL;
  double st[STATE_HEADER + MAXN + MAXN * MAXN];
  const int n = self->n;
  PyThread_acquire_lock(self->lock, WAIT_LOCK);
  self->active = 0;
  memcpy(st, self->st, sizeof st);
  PyThread_release_lock(self->lock);
  PyObject *xt = floats_tuple(st + STATE_HEADER, n);
  PyObject *pt = xt ? rows_tuple(st + STATE_HEADER + n, n) : NULL;
  if (!pt) {
    Py_XDECREF(xt);
    return NULL;
  }
  return Py_BuildValue("(NNddddd)", xt, pt, st[1], st[2], st[3], st[4], st[5]);
}

static PyObject *FastTracker_last(FastTracker *self, PyObject *Py_UNUSED(ignored)) {
  if (check_ready(self)) return NULL;
  bhm_fast_result res;
  double t = 0.0, v = 0.0, i = 0.0;
  PyThread_acquire_lock(self->lock, WAIT_LOCK);
  int has = self->has_last;
  if (has) {
    res = self->last;
    t = self->last_result_t;
    v = self->last_result_v;
    i = self->last_result_i;
  }
  PyThread_release_lock(self->lock);
  if (!has) Py_RETURN_NONE;
  PyObject *out = result_tuple(&res);
  return out ? Py_BuildValue("(dddN)", t, v, i, out) : NULL;
}

static PyObject *FastTracker_get_active(FastTracker *self, void *Py_UNUSED(closure)) {
  return PyBool_FromLong(self->active);
}

static PyObject *FastTracker_get_n_steps(FastTracker *self, void *Py_UNUSED(closure)) {
  return PyLong_FromUnsignedLongLong((unsigned long long)self->st[6]);
}

static PyObject *FastTracker_get_n_states(FastTracker *self, void *Py_UNUSED(closure)) {
  return PyLong_FromLong(self->n);
}

static PyMethodDef FastTracker_methods[] = {
    {"step", (PyCFunction)FastTracker_step, METH_VARARGS,
     "step(t_s, voltage_v, current_a) -> (soc, soc_std, x, p, voltage_pred_v, innovation_v, "
     "innovation_std_v), or None when the sample needs the Python path (nothing changed)."},
    {"load", (PyCFunction)FastTracker_load, METH_VARARGS,
     "load(x, p, last_t, last_v, last_i, mean_current, nis): take the tracker's state; active."},
    {"dump", (PyCFunction)FastTracker_dump, METH_NOARGS,
     "dump() -> (x, p, last_t, last_v, last_i, mean_current, nis): hand the state back; "
     "inactive until the next load."},
    {"last", (PyCFunction)FastTracker_last, METH_NOARGS,
     "last() -> (t_s, voltage_v, current_a, step result) of the last sample stepped here, or "
     "None."},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef FastTracker_getset[] = {
    {"active", (getter)FastTracker_get_active, NULL, "Whether the state is here (load..dump).",
     NULL},
    {"n_steps", (getter)FastTracker_get_n_steps, NULL, "Samples stepped here so far.", NULL},
    {"n_states", (getter)FastTracker_get_n_states, NULL, "Length of the state.", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject FastTrackerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "bhm_nodes.core._fast_tracker.FastTracker",
    .tp_doc = PyDoc_STR("One tracker's state for C callers of the compiled tracker step."),
    .tp_basicsize = sizeof(FastTracker),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)FastTracker_init,
    .tp_dealloc = (destructor)FastTracker_dealloc,
    .tp_methods = FastTracker_methods,
    .tp_getset = FastTracker_getset,
};

static bhm_fast_api api = {BHM_FAST_API_VERSION, &FastTrackerType, api_step};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fast_tracker",
                                    "A tracker's state for C callers of the compiled step.", -1,
                                    NULL};

PyMODINIT_FUNC PyInit__fast_tracker(void) {
  if (PyType_Ready(&FastTrackerType) < 0) return NULL;
  PyObject *m = PyModule_Create(&module);
  if (!m) return NULL;
  Py_INCREF(&FastTrackerType);
  if (PyModule_AddObject(m, "FastTracker", (PyObject *)&FastTrackerType) < 0) {
    Py_DECREF(&FastTrackerType);
    Py_DECREF(m);
    return NULL;
  }
  PyObject *capsule = PyCapsule_New(&api, BHM_FAST_CAPSULE, NULL);
  if (!capsule || PyModule_AddObject(m, "_C_API", capsule) < 0) {
    Py_XDECREF(capsule);
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
