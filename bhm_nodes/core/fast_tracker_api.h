/* The C interface of bhm_nodes.core._fast_tracker, for other extensions (the estimator's sample
 * loop): a capsule named BHM_FAST_CAPSULE holding a `bhm_fast_api`.
 *
 *   const bhm_fast_api *api = PyCapsule_Import(BHM_FAST_CAPSULE, 0);
 *   if (PyObject_TypeCheck(core, api->type)) ... api->step(core, t, v, i, lo, hi, &result) ...
 *
 * `step` needs no GIL (it takes the tracker's own lock): 1 = the sample was used and `result`
 * filled, 0 = declined (nothing changed: the sample needs the Python path of SocTracker). */
#ifndef BHM_FAST_TRACKER_API_H
#define BHM_FAST_TRACKER_API_H

#include <Python.h>

#define BHM_FAST_CAPSULE "bhm_nodes.core._fast_tracker._C_API"
#define BHM_FAST_API_VERSION 1
#define BHM_FAST_MAX_STATES 4

typedef struct {
  int n;                        /* number of states */
  double soc, soc_std;
  double x[BHM_FAST_MAX_STATES];
  double p[BHM_FAST_MAX_STATES * BHM_FAST_MAX_STATES];   /* row-major n x n */
  double voltage_pred_v, innovation_v, innovation_std_v;
} bhm_fast_result;

typedef struct {
  int version;
  PyTypeObject *type;
  /* One sample (time s, voltage V, current A discharge positive); declined unless the new SOC
   * is in [soc_lo, soc_hi). */
  int (*step)(PyObject *core, double t_s, double voltage_v, double current_a, double soc_lo,
              double soc_hi, bhm_fast_result *out);
} bhm_fast_api;

#endif
