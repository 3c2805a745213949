/* bhm_nodes.core._fast_tracker: the ordinary sample of SocTracker in C.
 *
 * A battery sampled at hundreds of hertz spends almost all of its samples in one state: the
 * filter running, the sample good, no gap, no divergence. `FastTracker` does exactly that step
 * (the checks, the step's current, the moving averages of the current and of the normalized
 * innovation, the EKF or Coulomb-counting step of a Thevenin or 2RC model with a polynomial or
 * table OCV and constant or SOC-tabulated parameters) and declines, changing nothing, every
 * sample that needs more: the first one, a bad one, a gap, a divergence, a non-finite result.
 * SocTracker (bhm_nodes/core/tracker.py) then takes the sample through its Python path, which
 * remains the reference, and hands the state back. The arithmetic is that of the float filters
 * (`FloatExtendedKalmanFilter`, `FloatCoulombCounter` and the models' `FloatStateModel`
 * methods), operation for operation and in the same order; the compiler must not contract
 * products and sums nor make pow(x, 2) x * x (setup.py builds with -ffp-contract=off and
 * -fno-builtin-pow). Only `exp` may differ from numpy's in the last bit.
 *
 *   core = FastTracker(filter, ocv, r0, branches, eta, capacity_c, q_density, r_v2,
 *                      current_std_a, charge_c, soc_gradient, v_low, v_high, max_gap_s,
 *                      divergence_tau_s, divergence_nis)
 *   core.load(x, p, last_t, last_v, last_i, mean_current, nis)    # active from here
 *   core.step(t, v, i) -> (soc, soc_std, x, p, v_pred, innovation, innovation_std) or None
 *   core.dump() -> (x, p, last_t, last_v, last_i, mean_current, nis)   # inactive from here
 *
 * `filter` is 'ekf' or 'cc'. `ocv` is ('polynomial', coef, dcoef) with the coefficients of the
 * voltage and of its slope in Horner order (highest power first), or ('table', soc, voltage,
 * slopes, scaled_slopes, scale). A parameter table is (breakpoints, values, slopes), a constant
 * ((), (value,), ()); `branches` holds one (r, c) pair of tables per RC branch, the states being
 * (soc, v_branch_1, ...). Other C code uses `step` through the capsule of fast_tracker_api.h.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#include "fast_tracker_api.h"

#define MAXN BHM_FAST_MAX_STATES

typedef struct {
  int n;            /* breakpoints; 0 = a constant */
  double constant;
  double *xp, *fp, *slopes;
} Table;

typedef struct {
  int polynomial;   /* 1: Horner coefficients; 0: a table */
  int n_coef, n_dcoef;
  double *coef, *dcoef;
  int n;            /* table knots */
  double *xp, *fp, *raw_slopes, *scaled_slopes;
  double scale;
} Ocv;

typedef struct {
  PyObject_HEAD
  PyThread_type_lock lock;
  int ready;        /* constructed */
  int ekf;          /* 1 EKF, 0 Coulomb counting */
  int n;            /* states */
  Ocv ocv;
  Table r0, r[MAXN - 1], c[MAXN - 1];
  double eta, capacity_c, q[MAXN], r_v2, current_std, charge_c, g[MAXN];
  double outer[MAXN][MAXN], scale;
  double v_low, v_high, max_gap_s, tau_s, nis_limit;
  /* the state while active */
  int active;
  double x[MAXN], p[MAXN][MAXN];
  double last_t, last_v, last_i, mean_current, nis;
  unsigned long long n_steps;
  int has_last;
  bhm_fast_result last;
  double last_result_t, last_result_v, last_result_i;   /* the sample of `last` */
  int constructed;  /* __init__ was called (once only) */
} FastTracker;

/* --- tables and curves: bhm_nodes.core.ocv.interp_at / segment_slope_at ------------------- */

static int bisect_right(const double *xp, int n, double x) {
  int lo = 0, hi = n;
  while (lo < hi) {
    int mid = (lo + hi) / 2;
    if (x < xp[mid])
      hi = mid;
    else
      lo = mid + 1;
  }
  return lo;
}

static double interp_at(double x, const double *xp, const double *fp, const double *slopes,
                        int n) {
  if (x != x) return x;
  if (x < xp[0]) return fp[0];
  if (x > xp[n - 1]) return fp[n - 1];
  int j = bisect_right(xp, n, x) - 1;
  if (j == n - 1 || xp[j] == x) return fp[j];
  double value = slopes[j] * (x - xp[j]) + fp[j];
  if (value != value) {
    value = slopes[j] * (x - xp[j + 1]) + fp[j + 1];
    if (value != value && fp[j] == fp[j + 1]) value = fp[j];
  }
  return value;
}

static double segment_slope_at(double x, const double *xp, const double *slopes, int n) {
  if (!(xp[0] <= x && x <= xp[n - 1])) return 0.0;
  int j = bisect_right(xp, n, x) - 1;
  if (j < 0) j = 0;
  if (j > n - 2) j = n - 2;
  return slopes[j];
}

static double table_value(const Table *t, double s) {
  return t->n ? interp_at(s, t->xp, t->fp, t->slopes, t->n) : t->constant;
}

static double table_slope(const Table *t, double s) {
  return t->n ? segment_slope_at(s, t->xp, t->slopes, t->n) : 0.0;
}

static double horner(const double *c, int n, double s) {
  double acc = c[0];
  for (int k = 1; k < n; ++k) acc = c[k] + acc * s;
  return acc;
}

static double ocv_voltage(const Ocv *o, double soc) {
  if (o->polynomial) {
    double s = soc < 0.0 ? 0.0 : soc > 1.0 ? 1.0 : soc;   /* NaN passes */
    return horner(o->coef, o->n_coef, s);
  }
  return interp_at(soc, o->xp, o->fp, o->raw_slopes, o->n) * o->scale;
}

static double ocv_slope(const Ocv *o, double soc) {
  if (o->polynomial) return (0.0 <= soc && soc <= 1.0) ? horner(o->dcoef, o->n_dcoef, soc) : 0.0;
  return segment_slope_at(soc, o->xp, o->scaled_slopes, o->n);
}

/* --- the model: TheveninModel / Rc2Model on floats ----------------------------------------- */

/* `predict_floats`: the step of `x` under `i` over `dt` into `xn`, its Jacobian into `f`. */
static void predict(const FastTracker *m, const double *x, double i, double dt, double *xn,
                    double f[MAXN][MAXN]) {
  const int n = m->n;
  double s = x[0];
  memset(f, 0, sizeof(double) * MAXN * MAXN);
  f[0][0] = 1.0;
  for (int b = 0; b + 1 < n; ++b) {
    double r = table_value(&m->r[b], s), c = table_value(&m->c[b], s);
    double dr = table_slope(&m->r[b], s), dc = table_slope(&m->c[b], s);
    double tau = r * c;
    double a = exp(-dt / tau);
    double v = x[b + 1];
    xn[b + 1] = a * v + r * (1.0 - a) * i;
    double da = a * dt / (tau * tau) * (dr * c + r * dc);
    f[b + 1][0] = da * (v - r * i) + dr * (1.0 - a) * i;
    f[b + 1][b + 1] = a;
  }
  xn[0] = s - m->eta * i * dt / m->capacity_c;
}

static double voltage(const FastTracker *m, const double *x, double i) {
  double s = x[0];
  double v = ocv_voltage(&m->ocv, s);
  for (int b = 1; b < m->n; ++b) v = v - x[b];
  return v - table_value(&m->r0, s) * i;
}

static void output_row(const FastTracker *m, const double *x, double i, double *h) {
  double s = x[0];
  h[0] = ocv_slope(&m->ocv, s) - i * table_slope(&m->r0, s);
  for (int b = 1; b < m->n; ++b) h[b] = -1.0;
}

/* `_OnFloats._process_noise_floats` with the model's constant SOC gradient. */
static void process_noise(const FastTracker *m, double dt, double q[MAXN][MAXN]) {
  const int n = m->n;
  double var = 0.0;
  int with_current = m->current_std > 0;
  if (with_current) {
    double sigma = m->current_std * dt / m->charge_c;
    var = pow(sigma, 2.0);
  }
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double d = i == j ? m->q[i] * dt : 0.0;
      q[i][j] = with_current ? d + m->outer[i][j] * var / m->scale : d;
    }
}

/* --- the filters' covariance arithmetic: estimators._kernel_source ------------------------- */

/* `sym((F P) F' + Q)` into `y`. */
static void propagate(int n, double f[MAXN][MAXN], double p[MAXN][MAXN], double q[MAXN][MAXN],
                      double y[MAXN][MAXN]) {
  double a[MAXN][MAXN], mm[MAXN][MAXN];
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double t = f[i][0] * p[0][j];
      for (int k = 1; k < n; ++k) t = t + f[i][k] * p[k][j];
      a[i][j] = t;
    }
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double t = a[i][0] * f[j][0];
      for (int k = 1; k < n; ++k) t = t + a[i][k] * f[j][k];
      mm[i][j] = t + q[i][j];
    }
  for (int i = 0; i < n; ++i)
    for (int j = i; j < n; ++j) y[i][j] = y[j][i] = 0.5 * (mm[i][j] + mm[j][i]);
}

/* `predict_update`: `propagate`, then the Joseph-form update of `x` (in place) and of the
 * covariance into `z`; returns the innovation variance. */
static double predict_update(int n, double f[MAXN][MAXN], double p[MAXN][MAXN],
                             double q[MAXN][MAXN], double *x, const double *h, double innovation,
                             double r, double z[MAXN][MAXN]) {
  double y[MAXN][MAXN], ph[MAXN] = {0}, k[MAXN], e[MAXN][MAXN], b[MAXN][MAXN], c[MAXN][MAXN];
  propagate(n, f, p, q, y);
  for (int i = 0; i < n; ++i) {
    double t = y[i][0] * h[0];
    for (int j = 1; j < n; ++j) t = t + y[i][j] * h[j];
    ph[i] = t;
  }
  double s = h[0] * ph[0];
  for (int i = 1; i < n; ++i) s = s + h[i] * ph[i];
  s = s + r;
  for (int i = 0; i < n; ++i) k[i] = ph[i] / s;   /* 0 gives inf or NaN, as numpy's division */
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) e[i][j] = (i == j ? 1.0 : 0.0) - k[i] * h[j];
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double t = e[i][0] * y[0][j];
      for (int l = 1; l < n; ++l) t = t + e[i][l] * y[l][j];
      b[i][j] = t;
    }
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double t = b[i][0] * e[j][0];
      for (int l = 1; l < n; ++l) t = t + b[i][l] * e[j][l];
      c[i][j] = t + r * (k[i] * k[j]);
    }
  for (int i = 0; i < n; ++i)
    for (int j = i; j < n; ++j) z[i][j] = z[j][i] = 0.5 * (c[i][j] + c[j][i]);
  for (int i = 0; i < n; ++i) x[i] = x[i] + k[i] * innovation;
  return s;
}

static double quadratic(int n, const double *g, double p[MAXN][MAXN]) {
  double t[MAXN] = {0};
  for (int j = 0; j < n; ++j) {
    double acc = g[0] * p[0][j];
    for (int i = 1; i < n; ++i) acc = acc + g[i] * p[i][j];
    t[j] = acc;
  }
  double out = t[0] * g[0];
  for (int j = 1; j < n; ++j) out = out + t[j] * g[j];
  return out;
}

/* --- the tracker's step --------------------------------------------------------------------- */

static int all_finite(const double *v, int n) {
  for (int k = 0; k < n; ++k)
    if (!isfinite(v[k])) return 0;
  return 1;
}

/* SocTracker.update for an ordinary sample; 0 = declined. The lock is held. */
static int step_locked(FastTracker *m, double t, double v, double i, double soc_lo,
                       double soc_hi, bhm_fast_result *out) {
  const int n = m->n;
  if (!m->active) return 0;
  if (!(isfinite(t) && isfinite(v) && isfinite(i))) return 0;
  if (!(m->v_low <= v && v <= m->v_high)) return 0;
  if (t <= m->last_t) return 0;
  double dt = t - m->last_t;
  if (dt > m->max_gap_s) return 0;   /* flagged in the estimate: the Python path words it */
  double current = 0.5 * (i + m->last_i);
  double mean_current = m->mean_current + (1.0 - exp(-dt / 30.0)) * (current - m->mean_current);
  double x[MAXN], f[MAXN][MAXN], q[MAXN][MAXN], p[MAXN][MAXN];
  predict(m, m->x, current, dt, x, f);
  process_noise(m, dt, q);
  double v_pred, innovation, innovation_std;
  if (m->ekf) {
    double h[MAXN];
    double v_prior = voltage(m, x, i);
    output_row(m, x, i, h);
    innovation = v - v_prior;
    double s = predict_update(n, f, m->p, q, x, h, innovation, m->r_v2, p);
    if (x[0] < 0.0) x[0] = 0.0; else if (x[0] > 1.0) x[0] = 1.0;
    v_pred = voltage(m, x, i);
    innovation_std = s >= 0.0 ? sqrt(s) : NAN;
  } else {
    propagate(n, f, m->p, q, p);
    if (x[0] < 0.0) x[0] = 0.0; else if (x[0] > 1.0) x[0] = 1.0;
    v_pred = voltage(m, x, i);
    innovation = v - v_pred;
    innovation_std = 0.0;
  }
  double nis = m->nis;
  if (innovation_std > 0) {
    double nis_k = pow(innovation / innovation_std, 2.0);
    nis = m->nis + (1.0 - exp(-dt / m->tau_s)) * (nis_k - m->nis);
    if (nis > m->nis_limit) return 0;   /* diverged: re-initialized by the Python path */
  }
  double qd = quadratic(n, m->g, p);
  double soc = x[0], soc_std = sqrt(0.0 > qd ? 0.0 : qd);
  double scalars[] = {soc_std, v_pred, innovation, innovation_std, mean_current, nis};
  if (!all_finite(x, n) || !all_finite(scalars, 6)) return 0;
  for (int r = 0; r < n; ++r)
    if (!all_finite(p[r], n)) return 0;
  if (!(soc_lo <= soc && soc < soc_hi)) return 0;
  /* commit */
  memcpy(m->x, x, sizeof x);
  memcpy(m->p, p, sizeof p);
  m->last_t = t;
  m->last_v = v;
  m->last_i = i;
  m->mean_current = mean_current;
  m->nis = nis;
  m->n_steps++;
  bhm_fast_result *res = &m->last;
  res->n = n;
  res->soc = soc;
  res->soc_std = soc_std;
  for (int r = 0; r < n; ++r) {
    res->x[r] = x[r];
    for (int c = 0; c < n; ++c) res->p[r * n + c] = p[r][c];
  }
  res->voltage_pred_v = v_pred;
  res->innovation_v = innovation;
  res->innovation_std_v = innovation_std;
  m->last_result_t = t;
  m->last_result_v = v;
  m->last_result_i = i;
  m->has_last = 1;
  if (out) *out = *res;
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

static int parse_table(PyObject *spec, const char *what, Table *t) {
  PyObject *bp, *values, *slopes;
  if (!PyArg_ParseTuple(spec, "OOO", &bp, &values, &slopes)) return -1;
  int nb, nv, ns;
  if (doubles(bp, what, &t->xp, &nb) || doubles(values, what, &t->fp, &nv) ||
      doubles(slopes, what, &t->slopes, &ns))
    return -1;
  if (nb == 0 && nv == 1 && ns == 0) {
    t->n = 0;
    t->constant = t->fp[0];
    return 0;
  }
  if (nb < 2 || nv != nb || ns != nb - 1) {
    PyErr_Format(PyExc_ValueError, "%s: a table needs n >= 2 breakpoints, n values and n - 1 "
                 "slopes (or (), (value,), ()), got %d, %d, %d", what, nb, nv, ns);
    return -1;
  }
  t->n = nb;
  return 0;
}

static int parse_ocv(PyObject *spec, Ocv *o) {
  if (!PyTuple_Check(spec) || PyTuple_GET_SIZE(spec) < 1) {
    PyErr_SetString(PyExc_TypeError, "ocv must be a tuple");
    return -1;
  }
  const char *kind = PyUnicode_AsUTF8(PyTuple_GET_ITEM(spec, 0));
  if (!kind) return -1;
  if (strcmp(kind, "polynomial") == 0) {
    PyObject *coef, *dcoef;
    const char *ignored;
    if (!PyArg_ParseTuple(spec, "sOO", &ignored, &coef, &dcoef)) return -1;
    o->polynomial = 1;
    if (doubles(coef, "ocv coefficients", &o->coef, &o->n_coef) ||
        doubles(dcoef, "ocv slope coefficients", &o->dcoef, &o->n_dcoef))
      return -1;
    if (o->n_coef < 1 || o->n_dcoef < 1) {
      PyErr_SetString(PyExc_ValueError, "ocv: empty coefficients");
      return -1;
    }
    return 0;
  }
  if (strcmp(kind, "table") == 0) {
    PyObject *xp, *fp, *raw, *scaled;
    const char *ignored;
    if (!PyArg_ParseTuple(spec, "sOOOOd", &ignored, &xp, &fp, &raw, &scaled, &o->scale))
      return -1;
    int nx, nf, nr, ns;
    if (doubles(xp, "ocv soc", &o->xp, &nx) || doubles(fp, "ocv voltage", &o->fp, &nf) ||
        doubles(raw, "ocv slopes", &o->raw_slopes, &nr) ||
        doubles(scaled, "ocv scaled slopes", &o->scaled_slopes, &ns))
      return -1;
    if (nx < 2 || nf != nx || nr != nx - 1 || ns != nx - 1) {
      PyErr_SetString(PyExc_ValueError, "ocv table: inconsistent lengths");
      return -1;
    }
    o->n = nx;
    return 0;
  }
  PyErr_Format(PyExc_ValueError, "ocv kind must be 'polynomial' or 'table', got %s", kind);
  return -1;
}

static void free_table(Table *t) {
  PyMem_Free(t->xp);
  PyMem_Free(t->fp);
  PyMem_Free(t->slopes);
  t->xp = t->fp = t->slopes = NULL;
}

static int FastTracker_init(FastTracker *self, PyObject *args, PyObject *kwds) {
  static char *kwlist[] = {"filter", "ocv", "r0", "branches", "eta", "capacity_c", "q_density",
                           "r_v2", "current_std_a", "charge_c", "soc_gradient", "v_low",
                           "v_high", "max_gap_s", "divergence_tau_s", "divergence_nis", NULL};
  const char *filter;
  PyObject *ocv, *r0, *branches, *q_density, *gradient;
  if (self->constructed) {   /* a second call would overwrite what the first one made */
    PyErr_SetString(PyExc_RuntimeError, "FastTracker cannot be initialized twice");
    return -1;
  }
  self->constructed = 1;
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "sOOOddOdddOddddd", kwlist, &filter, &ocv, &r0,
                                   &branches, &self->eta, &self->capacity_c, &q_density,
                                   &self->r_v2, &self->current_std, &self->charge_c, &gradient,
                                   &self->v_low, &self->v_high, &self->max_gap_s, &self->tau_s,
                                   &self->nis_limit))
    return -1;
  if (strcmp(filter, "ekf") == 0)
    self->ekf = 1;
  else if (strcmp(filter, "cc") == 0)
    self->ekf = 0;
  else {
    PyErr_Format(PyExc_ValueError, "filter must be 'ekf' or 'cc', got %s", filter);
    return -1;
  }
  Py_ssize_t n_branches = PySequence_Size(branches);
  if (n_branches < 0) return -1;
  if (n_branches < 1 || n_branches > MAXN - 1) {
    PyErr_Format(PyExc_ValueError, "1 to %d RC branches, got %zd", MAXN - 1, n_branches);
    return -1;
  }
  self->n = (int)n_branches + 1;
  if (parse_ocv(ocv, &self->ocv) || parse_table(r0, "r0", &self->r0)) return -1;
  for (Py_ssize_t b = 0; b < n_branches; ++b) {
    PyObject *pair = PySequence_GetItem(branches, b);
    PyObject *rt, *ct;
    int ok = pair && PyArg_ParseTuple(pair, "OO", &rt, &ct) &&
             !parse_table(rt, "branch r", &self->r[b]) && !parse_table(ct, "branch c", &self->c[b]);
    Py_XDECREF(pair);
    if (!ok) return -1;
  }
  if (fixed_doubles(q_density, "q_density", self->q, self->n) ||
      fixed_doubles(gradient, "soc_gradient", self->g, self->n))
    return -1;
  double sum = 0.0;
  for (int i = 0; i < self->n; ++i) {
    sum = sum + self->g[i] * self->g[i];
    for (int j = 0; j < self->n; ++j) self->outer[i][j] = self->g[i] * self->g[j];
  }
  self->scale = pow(1e-300 > sum ? 1e-300 : sum, 2.0);   /* Python's max(sum, 1e-300) */
  if (!(self->capacity_c > 0 && self->charge_c > 0 && self->tau_s > 0)) {
    PyErr_SetString(PyExc_ValueError, "capacity_c, charge_c and divergence_tau_s must be > 0");
    return -1;
  }
  self->ready = 1;
  return 0;
}

static PyObject *FastTracker_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
  FastTracker *self = (FastTracker *)PyType_GenericNew(type, args, kwds);
  if (!self) return NULL;
  self->lock = PyThread_allocate_lock();
  if (!self->lock) {
    Py_DECREF(self);
    return PyErr_NoMemory();
  }
  return (PyObject *)self;
}

static void FastTracker_dealloc(FastTracker *self) {
  if (self->lock) PyThread_free_lock(self->lock);
  PyMem_Free(self->ocv.coef);
  PyMem_Free(self->ocv.dcoef);
  PyMem_Free(self->ocv.xp);
  PyMem_Free(self->ocv.fp);
  PyMem_Free(self->ocv.raw_slopes);
  PyMem_Free(self->ocv.scaled_slopes);
  free_table(&self->r0);
  for (int b = 0; b < MAXN - 1; ++b) {
    free_table(&self->r[b]);
    free_table(&self->c[b]);
  }
  Py_TYPE(self)->tp_free((PyObject *)self);
}

static int check_ready(FastTracker *self) {
  if (!self->ready) PyErr_SetString(PyExc_RuntimeError, "FastTracker is not initialized");
  return self->ready ? 0 : -1;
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

/* The covariance (row-major) as a tuple of row tuples. */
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
  double x[MAXN], p[MAXN][MAXN];
  if (fixed_doubles(xs, "x", x, n)) return NULL;
  Py_ssize_t rows = PySequence_Size(ps);
  if (rows < 0) return NULL;
  if (rows != n) return PyErr_Format(PyExc_ValueError, "p: expected %d rows, got %zd", n, rows);
  for (int r = 0; r < n; ++r) {
    PyObject *row = PySequence_GetItem(ps, r);
    int bad = !row || fixed_doubles(row, "p row", p[r], n);
    Py_XDECREF(row);
    if (bad) return NULL;
  }
  PyThread_acquire_lock(self->lock, WAIT_LOCK);
  memcpy(self->x, x, sizeof x);
  memcpy(self->p, p, sizeof p);
  self->last_t = last_t;
  self->last_v = last_v;
  self->last_i = last_i;
  self->mean_current = mean_current;
  self->nis = nis;
  self->active = 1;
  PyThread_release_lock(self->lock);
  Py_RETURN_NONE;
}

static PyObject *FastTracker_dump(FastTracker *self, PyObject *Py_UNUSED(ignored)) {
  if (check_ready(self)) return NULL;
  double x[MAXN], p[MAXN * MAXN], last_t, last_v, last_i, mean_current, nis;
  const int n = self->n;
  PyThread_acquire_lock(self->lock, WAIT_LOCK);
  self->active = 0;
  for (int r = 0; r < n; ++r) {
    x[r] = self->x[r];
    for (int c = 0; c < n; ++c) p[r * n + c] = self->p[r][c];
  }
  last_t = self->last_t;
  last_v = self->last_v;
  last_i = self->last_i;
  mean_current = self->mean_current;
  nis = self->nis;
  PyThread_release_lock(self->lock);
  PyObject *xt = floats_tuple(x, n);
  PyObject *pt = xt ? rows_tuple(p, n) : NULL;
  if (!pt) {
    Py_XDECREF(xt);
    return NULL;
  }
  return Py_BuildValue("(NNddddd)", xt, pt, last_t, last_v, last_i, mean_current, nis);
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
  return PyLong_FromUnsignedLongLong(self->n_steps);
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
    .tp_doc = PyDoc_STR("SocTracker's ordinary sample in C (see the module)."),
    .tp_basicsize = sizeof(FastTracker),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = FastTracker_new,
    .tp_init = (initproc)FastTracker_init,
    .tp_dealloc = (destructor)FastTracker_dealloc,
    .tp_methods = FastTracker_methods,
    .tp_getset = FastTracker_getset,
};

static bhm_fast_api api = {BHM_FAST_API_VERSION, &FastTrackerType, api_step};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fast_tracker",
                                    "SocTracker's ordinary sample in C.", -1, NULL};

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
