/* bhm_nodes.ros._sample_loop: the estimator's per-sample path in C, on the rclpy node's rcl handle.
 *
 * rclpy spends about half a millisecond of CPU per message in its executor, its (de)serialization
 * and the Python message objects, more than the 2.5 ms a 400 Hz battery allows four estimators on
 * one core. `SampleLoop` owns the subscription to the sensor topic and the two publishers of every
 * sample (bhm/soc, bhm/battery_state) through rcl, the C library rclpy wraps, on the node rclpy
 * created (same name, namespace, remappings, context), and runs a thread that waits for samples,
 * takes them as C structs, hands the numbers of each to a Python callable (the node's one
 * per-sample code path, the same as the rclpy subscription's) and publishes what it returns.
 * Everything else of the node (parameters, timers, bhm/eod, diagnostics) stays with rclpy.
 *
 *   loop = SampleLoop(node.handle.pointer, callback, input_topic, soc_topic, state_topic,
 *                     input_qos, output_qos, frame_id, model, estimator, state_names)
 *   loop.start(); ...; loop.close()      # close before the node is destroyed
 *
 * `*_qos` are (history, depth, reliability, durability) with rmw's enum values (rclpy's policy
 * enums have the same values). `callback(sec, nanosec, voltage, current, temperature,
 * power_supply_health, design_capacity)` gets the BatteryState's numbers as they are (ROS
 * sign) and returns None (nothing to publish) or
 *   (soc_fields, state, covariance, status, status_message, state_fields)
 * with soc_fields the 12 floats of SocEstimate from `soc` to `innovation_std_v` in message
 * order, state/covariance float64 buffers, and state_fields (percentage, capacity, charge,
 * design_capacity, power_supply_health) of the output BatteryState (the input otherwise).
 * An exception in the callback or a malformed return is printed and counted, never fatal.
 *
 * `EstimateLoop(node_pointer, callback, input_topic, input_qos)` is the same machinery for the
 * prognoser's input: it takes each SocEstimate and calls `callback(sec, nanosec, soc, soc_std,
 * voltage_v, current_a, voltage_pred_v, innovation_v, innovation_std_v, status,
 * status_message, state, covariance)` (tuples of floats), publishing nothing.
 *
 * `loop.set_fast(core, capacity_ah, *conversions.fast_path_conversions())` gives it the tracker's
 * compiled step (held by bhm_nodes.core._fast_tracker), the health table and the current's sign:
 * each sample goes to it first, without Python, and only the samples it declines go to the
 * callback. The callback's node keeps the loop told of what the outputs need of it:
 * `set_soc_level(level, lo, hi)` (a sample whose SOC leaves [lo, hi) goes to the callback, which
 * updates the level) and `set_rul_warning(level, until)` (the prognoser's warning, holding until
 * the time.monotonic() `until`). `counts()` says how many samples took the fast path, and
 * `last_fast_time()` when the last did (time.monotonic(), None before the first).
 *
 * `recent()` hands over the numbers of every sample taken since the last call, both paths:
 * `(data, lost)`, data the bytes of (t, voltage, current) float64 triples (ROS sign), lost how
 * many fell out of the buffer (RECENT_SIZE) before being handed over. The node's input watch
 * reads them, so that it sees the whole stream without a Python call per sample.
 *
 * The Python work runs on the loop's own thread, woken by the rmw's new-message callback. Not
 * inside that callback: it runs on Fast DDS's receiving thread, which an rclpy call creating or
 * destroying an entity waits for while holding the GIL (rclpy does that when `use_sim_time`
 * changes, for one), so taking the GIL there can deadlock the process.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <pthread.h>
#include <math.h>
#include <string.h>
#include <time.h>

#include <rcl/rcl.h>
#include <rcl/error_handling.h>
#include <rosidl_runtime_c/string_functions.h>
#include <rosidl_runtime_c/primitives_sequence_functions.h>
#include <sensor_msgs/msg/battery_state.h>
#include <bhm_msgs/msg/soc_estimate.h>

#include "fast_tracker_api.h"

#define HEALTH_LEVELS 3   /* warning levels ok, low, critical: conversions.WARNING_LEVELS */
#define RECENT_SIZE 4096  /* samples kept for recent(): 10 s at 400 Hz */

typedef struct {
  PyObject_HEAD
  rcl_node_t *node;
  PyObject *callback;
  rcl_subscription_t sub;
  rcl_publisher_t soc_pub;
  rcl_publisher_t state_pub;
  rcl_guard_condition_t stop_guard;
  rcl_wait_set_t wait_set;
  int entities;         /* bit mask of the initialized entities, for a partial clean-up */
  pthread_t thread;
  int running;
  volatile int stop;
  /* Woken by the rmw's new-message callback where it has one (Fast DDS does): cheaper than an
   * rcl wait set, which attaches and detaches its conditions on every wait. */
  int notified;
  pthread_mutex_t mutex;
  pthread_cond_t cond;
  int pending;
  int kind;             /* KIND_SAMPLE (SampleLoop) or KIND_ESTIMATE (EstimateLoop) */
  sensor_msgs__msg__BatteryState in;
  bhm_msgs__msg__SocEstimate estimate_in;
  sensor_msgs__msg__BatteryState state_out;
  bhm_msgs__msg__SocEstimate soc_out;
  unsigned long long n_taken, n_published, n_errors;
  /* The fast path (set_fast): SocTracker's C step, called here without Python, and what the
   * outputs need of the node: its SOC level with the band of SOC that keeps it, the
   * prognoser's warning and until when it holds (CLOCK_MONOTONIC, s), the capacity. Guarded by
   * fast_mutex (set from Python threads, read by the loop's). */
  pthread_mutex_t fast_mutex;
  PyObject *fast_core;
  const bhm_fast_api *fast_api;
  int soc_level;
  double soc_lo, soc_hi;
  int rul_level;
  double rul_until_s;
  double capacity_ah;
  uint8_t health[HEALTH_LEVELS * 256];   /* conversions.fast_path_conversions */
  double discharge_sign;
  unsigned long long n_fast;
  double last_fast_s;
  /* Every sample's numbers for recent(), a ring guarded by recent_mutex. */
  pthread_mutex_t recent_mutex;
  double recent[RECENT_SIZE][3];
  unsigned long long n_recent, n_recent_read;
} SampleLoop;

/* Clean-up calls whose failure leaves nothing to do but go on. */
#define IGNORE(call) do { rcl_ret_t ignored_ = (call); (void)ignored_; } while (0)

enum { KIND_SAMPLE = 0, KIND_ESTIMATE = 1 };
enum { E_SUB = 1, E_SOC = 2, E_STATE = 4, E_GUARD = 8, E_WAIT = 16, E_MSGS = 32 };

static PyObject *rcl_error(const char *what) {
  PyErr_Format(PyExc_RuntimeError, "%s failed: %s", what, rcl_get_error_string().str);
  rcl_reset_error();
  return NULL;
}

static int parse_qos(PyObject *tuple, rmw_qos_profile_t *qos) {
  int history, depth, reliability, durability;
  if (!PyArg_ParseTuple(tuple, "iiii", &history, &depth, &reliability, &durability)) return -1;
  if (depth < 0) {
    PyErr_SetString(PyExc_ValueError, "QoS depth must be >= 0");
    return -1;
  }
  *qos = rmw_qos_profile_default;
  qos->history = (enum rmw_qos_history_policy_e)history;
  qos->depth = (size_t)depth;
  qos->reliability = (enum rmw_qos_reliability_policy_e)reliability;
  qos->durability = (enum rmw_qos_durability_policy_e)durability;
  return 0;
}

static void release(SampleLoop *self) {
  /* rcl entities first (they need the node), then the messages. */
  if (self->notified) {
    IGNORE(rcl_subscription_set_on_new_message_callback(&self->sub, NULL, NULL));
    self->notified = 0;
  }
  if (self->entities & E_WAIT) IGNORE(rcl_wait_set_fini(&self->wait_set));
  if (self->entities & E_GUARD) IGNORE(rcl_guard_condition_fini(&self->stop_guard));
  if (self->entities & E_SUB) IGNORE(rcl_subscription_fini(&self->sub, self->node));
  if (self->entities & E_SOC) IGNORE(rcl_publisher_fini(&self->soc_pub, self->node));
  if (self->entities & E_STATE) IGNORE(rcl_publisher_fini(&self->state_pub, self->node));
  if (self->entities & E_MSGS) {
    sensor_msgs__msg__BatteryState__fini(&self->in);
    bhm_msgs__msg__SocEstimate__fini(&self->estimate_in);
    sensor_msgs__msg__BatteryState__fini(&self->state_out);
    bhm_msgs__msg__SocEstimate__fini(&self->soc_out);
  }
  rcl_reset_error();
  self->entities = 0;
}

static int init_strings(SampleLoop *self, const char *frame_id, const char *model,
                        const char *estimator, PyObject *names) {
  bhm_msgs__msg__SocEstimate *out = &self->soc_out;
  Py_ssize_t n = PySequence_Size(names);
  if (n < 0) return -1;
  if (!rosidl_runtime_c__String__assign(&out->header.frame_id, frame_id) ||
      !rosidl_runtime_c__String__assign(&out->model, model) ||
      !rosidl_runtime_c__String__assign(&out->estimator, estimator) ||
      !rosidl_runtime_c__String__Sequence__init(&out->state_names, (size_t)n) ||
      !rosidl_runtime_c__double__Sequence__init(&out->state, (size_t)n) ||
      !rosidl_runtime_c__double__Sequence__init(&out->covariance, (size_t)(n * n))) {
    PyErr_NoMemory();
    return -1;
  }
  for (Py_ssize_t k = 0; k < n; ++k) {
    PyObject *item = PySequence_GetItem(names, k);
    const char *text = item ? PyUnicode_AsUTF8(item) : NULL;
    int ok = text && rosidl_runtime_c__String__assign(&out->state_names.data[k], text);
    Py_XDECREF(item);
    if (!ok) {
      if (!PyErr_Occurred()) PyErr_NoMemory();
      return -1;
    }
  }
  return 0;
}

/* The rmw's callback, on a middleware thread: only note that samples wait and wake the loop. */
static void on_new_message(const void *user_data, size_t number_of_events) {
  SampleLoop *self = (SampleLoop *)user_data;
  (void)number_of_events;
  pthread_mutex_lock(&self->mutex);
  self->pending = 1;
  pthread_cond_signal(&self->cond);
  pthread_mutex_unlock(&self->mutex);
}

static int init_waiting(SampleLoop *self);

/* What both loops set up first: the checks, the callback, the messages and the subscription to
 * `input_topic`; -1 with a Python exception set (and whatever was made released). */
static int init_input(SampleLoop *self, int kind, unsigned long long pointer, PyObject *callback,
                      const rosidl_message_type_support_t *type_support,
                      const char *input_topic, PyObject *input_qos) {
  if (self->entities || self->running) {
    PyErr_SetString(PyExc_RuntimeError, "the loop is already initialized");
    return -1;
  }
  if (!PyCallable_Check(callback)) {
    PyErr_SetString(PyExc_TypeError, "callback must be callable");
    return -1;
  }
  rmw_qos_profile_t in_qos;
  if (parse_qos(input_qos, &in_qos)) return -1;
  self->node = (rcl_node_t *)(uintptr_t)pointer;
  if (!rcl_node_is_valid(self->node)) {
    rcl_reset_error();
    PyErr_SetString(PyExc_ValueError, "node_pointer is not a valid rcl node");
    return -1;
  }
  self->kind = kind;
  Py_INCREF(callback);
  Py_XSETREF(self->callback, callback);
  sensor_msgs__msg__BatteryState__init(&self->in);
  bhm_msgs__msg__SocEstimate__init(&self->estimate_in);
  sensor_msgs__msg__BatteryState__init(&self->state_out);
  bhm_msgs__msg__SocEstimate__init(&self->soc_out);
  self->entities |= E_MSGS;
  rcl_subscription_options_t sub_options = rcl_subscription_get_default_options();
  sub_options.qos = in_qos;
  self->sub = rcl_get_zero_initialized_subscription();
  if (rcl_subscription_init(&self->sub, self->node, type_support, input_topic, &sub_options) !=
      RCL_RET_OK) {
    rcl_error("rcl_subscription_init");
    release(self);
    return -1;
  }
  self->entities |= E_SUB;
  return 0;
}

static int SampleLoop_init(SampleLoop *self, PyObject *args, PyObject *kwds) {
  static char *kwlist[] = {"node_pointer", "callback", "input_topic", "soc_topic", "state_topic",
                           "input_qos", "output_qos", "frame_id", "model", "estimator",
                           "state_names", NULL};
  unsigned long long pointer;
  PyObject *callback, *input_qos, *output_qos, *names;
  const char *input_topic, *soc_topic, *state_topic, *frame_id, *model, *estimator;
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "KOsssOOsssO", kwlist, &pointer, &callback,
                                   &input_topic, &soc_topic, &state_topic, &input_qos,
                                   &output_qos, &frame_id, &model, &estimator, &names))
    return -1;
  rmw_qos_profile_t out_qos;
  if (parse_qos(output_qos, &out_qos)) return -1;
  if (init_input(self, KIND_SAMPLE, pointer, callback,
                 ROSIDL_GET_MSG_TYPE_SUPPORT(sensor_msgs, msg, BatteryState), input_topic,
                 input_qos))
    return -1;
  if (init_strings(self, frame_id, model, estimator, names)) goto fail;
  rcl_publisher_options_t pub_options = rcl_publisher_get_default_options();
  pub_options.qos = out_qos;
  self->soc_pub = rcl_get_zero_initialized_publisher();
  if (rcl_publisher_init(&self->soc_pub, self->node,
                         ROSIDL_GET_MSG_TYPE_SUPPORT(bhm_msgs, msg, SocEstimate), soc_topic,
                         &pub_options) != RCL_RET_OK) {
    rcl_error("rcl_publisher_init (SocEstimate)");
    goto fail;
  }
  self->entities |= E_SOC;
  self->state_pub = rcl_get_zero_initialized_publisher();
  if (rcl_publisher_init(&self->state_pub, self->node,
                         ROSIDL_GET_MSG_TYPE_SUPPORT(sensor_msgs, msg, BatteryState),
                         state_topic, &pub_options) != RCL_RET_OK) {
    rcl_error("rcl_publisher_init (BatteryState)");
    goto fail;
  }
  self->entities |= E_STATE;
  if (init_waiting(self)) goto fail;
  return 0;
fail:
  release(self);
  return -1;
}

/* The stop guard condition, the wait set and the new-message callback of an initialized
 * subscription; -1 with a Python exception set on failure. */
static int init_waiting(SampleLoop *self) {
  self->stop_guard = rcl_get_zero_initialized_guard_condition();
  if (rcl_guard_condition_init(&self->stop_guard, self->node->context,
                               rcl_guard_condition_get_default_options()) != RCL_RET_OK) {
    rcl_error("rcl_guard_condition_init");
    return -1;
  }
  self->entities |= E_GUARD;
  self->wait_set = rcl_get_zero_initialized_wait_set();
  if (rcl_wait_set_init(&self->wait_set, 1, 1, 0, 0, 0, 0, self->node->context,
                        rcl_get_default_allocator()) != RCL_RET_OK) {
    rcl_error("rcl_wait_set_init");
    return -1;
  }
  self->entities |= E_WAIT;
  if (rcl_subscription_set_on_new_message_callback(&self->sub, on_new_message, self) ==
      RCL_RET_OK) {
    self->notified = 1;
  } else {
    rcl_reset_error();   /* RCL_RET_UNSUPPORTED: the wait set it is */
  }
  return 0;
}

/* A float64 sequence field set to `n` values; 0 when out of memory. */
static int set_doubles(rosidl_runtime_c__double__Sequence *seq, const double *values, size_t n) {
  if (seq->size != n) {
    rosidl_runtime_c__double__Sequence__fini(seq);
    if (!rosidl_runtime_c__double__Sequence__init(seq, n)) return 0;
  }
  if (n) memcpy(seq->data, values, n * sizeof(double));
  return 1;
}

/* Fill the outputs from the callback's answer; 1 = publish, 0 = nothing to publish, -1 = error
 * (a Python exception is set). Called with the GIL held. */
static int fill_outputs(SampleLoop *self, PyObject *answer) {
  if (answer == Py_None) return 0;
  PyObject *soc_fields, *state, *covariance, *state_fields;
  int status;
  const char *status_message;
  if (!PyArg_ParseTuple(answer, "OOOisO", &soc_fields, &state, &covariance, &status,
                        &status_message, &state_fields))
    return -1;
  bhm_msgs__msg__SocEstimate *out = &self->soc_out;
  double *fields[] = {&out->soc, &out->soc_std, &out->soc_lower, &out->soc_upper,
                      &out->charge_ah, &out->capacity_ah, &out->voltage_v,
                      &out->current_a, &out->power_w, &out->voltage_pred_v,
                      &out->innovation_v, &out->innovation_std_v};
  const Py_ssize_t n_fields = (Py_ssize_t)(sizeof fields / sizeof fields[0]);
  if (!PyTuple_Check(soc_fields) || PyTuple_GET_SIZE(soc_fields) != n_fields) {
    PyErr_Format(PyExc_ValueError, "soc_fields must be a tuple of %zd floats", n_fields);
    return -1;
  }
  for (Py_ssize_t k = 0; k < n_fields; ++k) {
    double v = PyFloat_AsDouble(PyTuple_GET_ITEM(soc_fields, k));
    if (v == -1.0 && PyErr_Occurred()) return -1;
    *fields[k] = v;
  }
  PyObject *arrays[] = {state, covariance};
  rosidl_runtime_c__double__Sequence *targets[] = {&out->state, &out->covariance};
  for (int k = 0; k < 2; ++k) {
    Py_buffer view;
    if (PyObject_GetBuffer(arrays[k], &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    int ok = view.itemsize == sizeof(double) && view.format && strcmp(view.format, "d") == 0;
    if (ok) {
      ok = set_doubles(targets[k], (const double *)view.buf,
                       (size_t)(view.len / (Py_ssize_t)sizeof(double)));
      if (!ok) PyErr_NoMemory();
    } else {
      PyErr_SetString(PyExc_TypeError, "state and covariance must be float64 buffers");
    }
    PyBuffer_Release(&view);
    if (!ok) return -1;
  }
  if (status < 0 || status > 255) {
    PyErr_Format(PyExc_ValueError, "status %d out of range", status);
    return -1;
  }
  out->status = (uint8_t)status;
  if (!rosidl_runtime_c__String__assign(&out->status_message, status_message)) {
    PyErr_NoMemory();
    return -1;
  }
  double percentage, capacity, charge, design_capacity;
  int health;
  if (!PyArg_ParseTuple(state_fields, "ddddi", &percentage, &capacity, &charge,
                        &design_capacity, &health))
    return -1;
  sensor_msgs__msg__BatteryState *st = &self->state_out;
  if (!sensor_msgs__msg__BatteryState__copy(&self->in, st)) {
    PyErr_NoMemory();
    return -1;
  }
  st->percentage = (float)percentage;
  st->capacity = (float)capacity;
  st->charge = (float)charge;
  st->design_capacity = (float)design_capacity;
  st->power_supply_health = (uint8_t)health;
  out->header.stamp = self->in.header.stamp;
  return 1;
}

/* Print the callback's exception (not kept in sys.last_*; a SystemExit there is only reported:
 * the loop's thread is not the place to end the interpreter). GIL held. */
static void report_error(void) {
  if (PyErr_ExceptionMatches(PyExc_SystemExit)) {
    PyErr_Clear();
    fprintf(stderr, "bhm_nodes.ros._sample_loop: SystemExit in a callback ignored\n");
    return;
  }
  PyErr_PrintEx(0);
}

/* time.monotonic(), converted as CPython does (nanoseconds / 1e9) */
static double monotonic_s(void) {
  struct timespec now;
  clock_gettime(CLOCK_MONOTONIC, &now);
  return (double)((long long)now.tv_sec * 1000000000LL + now.tv_nsec) / 1e9;
}

/* conversions.power_supply_health, through the table it made (set_fast) */
static uint8_t power_supply_health(const SampleLoop *self, int level, int source) {
  level = level < 0 ? 0 : level >= HEALTH_LEVELS ? HEALTH_LEVELS - 1 : level;
  return self->health[level * 256 + (source & 0xff)];
}

/* Python's min(max(v, 0.0), 1.0) */
static double clip01(double v) {
  v = 0.0 > v ? 0.0 : v;
  return 1.0 < v ? 1.0 : v;
}

/* The outputs of a sample the C step took, as on_sample's answer would fill them
 * (conversions.soc_estimate_fields and battery_state_fields); 0 when out of memory. */
static int fill_fast_outputs(SampleLoop *self, const bhm_fast_result *res, double v, double i,
                             int level) {
  const sensor_msgs__msg__BatteryState *in = &self->in;
  bhm_msgs__msg__SocEstimate *out = &self->soc_out;
  double soc = res->soc, sd = res->soc_std, cap = self->capacity_ah;
  out->soc = soc;
  out->soc_std = sd;
  out->soc_lower = clip01(soc - 2.0 * sd);
  out->soc_upper = clip01(soc + 2.0 * sd);
  out->charge_ah = soc * cap;
  out->capacity_ah = cap;
  out->voltage_v = v;
  out->current_a = i / self->discharge_sign;   /* BatteryState's sign, as the message's */
  out->power_w = v * out->current_a;
  out->voltage_pred_v = res->voltage_pred_v;
  out->innovation_v = res->innovation_v;
  out->innovation_std_v = res->innovation_std_v;
  size_t n = (size_t)res->n;
  if (!set_doubles(&out->state, res->x, n) || !set_doubles(&out->covariance, res->p, n * n))
    return 0;
  out->status = 0;
  if (out->status_message.size && !rosidl_runtime_c__String__assign(&out->status_message, ""))
    return 0;
  out->header.stamp = in->header.stamp;
  sensor_msgs__msg__BatteryState *st = &self->state_out;
  if (!sensor_msgs__msg__BatteryState__copy(in, st)) return 0;
  st->percentage = (float)soc;
  st->capacity = (float)cap;
  st->charge = (float)(soc * cap);
  st->design_capacity = isnan(in->design_capacity) ? (float)cap : in->design_capacity;
  st->power_supply_health = power_supply_health(self, level, (int)in->power_supply_health);
  return 1;
}

/* The sample through the C step: 1 = taken (outputs filled), 0 = for the callback, -1 = taken
 * but its outputs could not be filled. No GIL needed. */
static int fast_sample(SampleLoop *self) {
  const sensor_msgs__msg__BatteryState *in = &self->in;
  int done = 0;
  pthread_mutex_lock(&self->fast_mutex);
  if (self->fast_core) {
    /* The numbers on_sample would get: conversions.sample_from_numbers */
    double t = (double)in->header.stamp.sec + 1e-9 * (double)in->header.stamp.nanosec;
    double v = (double)in->voltage, i = self->discharge_sign * (double)in->current;
    bhm_fast_result res;
    done = self->fast_api->step(self->fast_core, t, v, i, self->soc_lo, self->soc_hi, &res);
    if (done) {
      double now = monotonic_s();
      int level = self->soc_level;
      if (now <= self->rul_until_s && self->rul_level > level) level = self->rul_level;
      self->n_fast++;
      self->last_fast_s = now;
      if (!fill_fast_outputs(self, &res, v, i, level)) done = -1;
    }
  }
  pthread_mutex_unlock(&self->fast_mutex);
  return done;
}

static void publish_outputs(SampleLoop *self) {
  if (rcl_publish(&self->soc_pub, &self->soc_out, NULL) != RCL_RET_OK ||
      rcl_publish(&self->state_pub, &self->state_out, NULL) != RCL_RET_OK) {
    self->n_errors++;
    rcl_reset_error();
    return;
  }
  self->n_published++;
}

/* Called without the GIL, with this thread's own Python thread state. */
static void handle_sample(SampleLoop *self, PyThreadState *thread_state) {
  const sensor_msgs__msg__BatteryState *in = &self->in;
  pthread_mutex_lock(&self->recent_mutex);
  double *kept = self->recent[self->n_recent % RECENT_SIZE];
  kept[0] = (double)in->header.stamp.sec + 1e-9 * (double)in->header.stamp.nanosec;
  kept[1] = (double)in->voltage;
  kept[2] = (double)in->current;
  self->n_recent++;
  pthread_mutex_unlock(&self->recent_mutex);
  int fast = fast_sample(self);
  if (fast) {
    if (fast > 0)
      publish_outputs(self);
    else
      self->n_errors++;
    return;
  }
  PyEval_RestoreThread(thread_state);
  PyObject *answer = PyObject_CallFunction(
      self->callback, "iIdddid", (int)in->header.stamp.sec, (unsigned int)in->header.stamp.nanosec,
      (double)in->voltage, (double)in->current, (double)in->temperature,
      (int)in->power_supply_health, (double)in->design_capacity);
  int publish = answer ? fill_outputs(self, answer) : -1;
  Py_XDECREF(answer);
  if (publish < 0) {
    self->n_errors++;
    report_error();
  }
  (void)PyEval_SaveThread();
  if (publish > 0) publish_outputs(self);
}

/* EstimateLoop: the numbers of one SocEstimate to the callback (its answer is ignored). */
static void handle_estimate(SampleLoop *self, PyThreadState *thread_state) {
  const bhm_msgs__msg__SocEstimate *in = &self->estimate_in;
  PyEval_RestoreThread(thread_state);
  PyObject *state = PyTuple_New((Py_ssize_t)in->state.size);
  PyObject *covariance = PyTuple_New((Py_ssize_t)in->covariance.size);
  PyObject *answer = NULL;
  if (state && covariance) {
    for (size_t k = 0; k < in->state.size; ++k)
      PyTuple_SET_ITEM(state, (Py_ssize_t)k, PyFloat_FromDouble(in->state.data[k]));
    for (size_t k = 0; k < in->covariance.size; ++k)
      PyTuple_SET_ITEM(covariance, (Py_ssize_t)k, PyFloat_FromDouble(in->covariance.data[k]));
    answer = PyObject_CallFunction(
        self->callback, "iIdddddddis#OO", (int)in->header.stamp.sec,
        (unsigned int)in->header.stamp.nanosec, in->soc, in->soc_std, in->voltage_v,
        in->current_a, in->voltage_pred_v, in->innovation_v, in->innovation_std_v,
        (int)in->status, in->status_message.data ? in->status_message.data : "",
        (Py_ssize_t)in->status_message.size, state, covariance);
  }
  Py_XDECREF(state);
  Py_XDECREF(covariance);
  if (!answer) {
    self->n_errors++;
    report_error();
  }
  Py_XDECREF(answer);
  (void)PyEval_SaveThread();
}

/* Take and handle every message waiting (called without the GIL). */
static void take_all(SampleLoop *self, PyThreadState *thread_state) {
  void *message = self->kind == KIND_ESTIMATE ? (void *)&self->estimate_in : (void *)&self->in;
  while (!self->stop) {
    rmw_message_info_t info;
    rcl_ret_t ret = rcl_take(&self->sub, message, &info, NULL);
    if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) break;
    if (ret != RCL_RET_OK) {
      self->n_errors++;
      rcl_reset_error();
      break;
    }
    self->n_taken++;
    if (self->kind == KIND_ESTIMATE)
      handle_estimate(self, thread_state);
    else
      handle_sample(self, thread_state);
  }
}

/* Wait up to 200 ms for samples: 1 = there may be some, 0 = none yet, -1 = stop. */
static int wait_for_samples(SampleLoop *self) {
  if (self->notified) {
    struct timespec until;
    clock_gettime(CLOCK_REALTIME, &until);
    until.tv_nsec += 200000000L;
    if (until.tv_nsec >= 1000000000L) {
      until.tv_sec += 1;
      until.tv_nsec -= 1000000000L;
    }
    pthread_mutex_lock(&self->mutex);
    int timed_out = 0;
    while (!self->pending && !self->stop && !timed_out)
      timed_out = pthread_cond_timedwait(&self->cond, &self->mutex, &until) != 0;
    int ready = self->pending;
    self->pending = 0;
    pthread_mutex_unlock(&self->mutex);
    return self->stop ? -1 : ready;
  }
  if (rcl_wait_set_clear(&self->wait_set) != RCL_RET_OK ||
      rcl_wait_set_add_subscription(&self->wait_set, &self->sub, NULL) != RCL_RET_OK ||
      rcl_wait_set_add_guard_condition(&self->wait_set, &self->stop_guard, NULL) != RCL_RET_OK) {
    rcl_reset_error();
    return -1;
  }
  rcl_ret_t ret = rcl_wait(&self->wait_set, RCL_MS_TO_NS(200));
  if (ret == RCL_RET_OK) return 1;
  if (ret != RCL_RET_TIMEOUT) rcl_reset_error();   /* e.g. the context shut down under it */
  return 0;
}

static void *run(void *arg) {
  SampleLoop *self = (SampleLoop *)arg;
  /* One Python thread state for the thread's life (not one per sample, as PyGILState_Ensure
   * and Release around each call would make), the GIL held only inside the callback. */
  PyGILState_STATE gil = PyGILState_Ensure();
  PyThreadState *thread_state = PyEval_SaveThread();
  while (!self->stop && rcl_context_is_valid(self->node->context)) {
    int ready = wait_for_samples(self);
    if (ready < 0) break;
    if (!ready) continue;
    take_all(self, thread_state);
  }
  PyEval_RestoreThread(thread_state);
  PyGILState_Release(gil);
  return NULL;
}

static PyObject *SampleLoop_start(SampleLoop *self, PyObject *Py_UNUSED(ignored)) {
  if (!(self->entities & E_WAIT)) {
    PyErr_SetString(PyExc_RuntimeError, "SampleLoop is closed");
    return NULL;
  }
  if (self->running) Py_RETURN_NONE;
  self->stop = 0;
  if (pthread_create(&self->thread, NULL, run, self) != 0) {
    PyErr_SetString(PyExc_RuntimeError, "cannot start the sample thread");
    return NULL;
  }
  self->running = 1;
  Py_RETURN_NONE;
}

static void swap_fast_core(SampleLoop *self, PyObject *core, const bhm_fast_api *api,
                           double capacity_ah, const uint8_t *health, double discharge_sign);

static void stop_thread(SampleLoop *self) {
  if (!self->running) return;
  pthread_mutex_lock(&self->mutex);
  self->stop = 1;
  pthread_cond_signal(&self->cond);
  pthread_mutex_unlock(&self->mutex);
  if (self->entities & E_GUARD) {
    IGNORE(rcl_trigger_guard_condition(&self->stop_guard));
    rcl_reset_error();
  }
  /* The thread may be waiting for the GIL in the callback: release it while joining. */
  Py_BEGIN_ALLOW_THREADS
  pthread_join(self->thread, NULL);
  Py_END_ALLOW_THREADS
  self->running = 0;
}

static PyObject *SampleLoop_close(SampleLoop *self, PyObject *Py_UNUSED(ignored)) {
  stop_thread(self);
  release(self);
  swap_fast_core(self, NULL, NULL, 0.0, NULL, 0.0);
  Py_RETURN_NONE;
}

static PyObject *SampleLoop_counts(SampleLoop *self, PyObject *Py_UNUSED(ignored)) {
  return Py_BuildValue("{s:K,s:K,s:K,s:K}", "taken", self->n_taken, "published",
                       self->n_published, "errors", self->n_errors, "fast", self->n_fast);
}

static const bhm_fast_api *fast_api(void) {
  static const bhm_fast_api *api = NULL;
  if (!api) {
    api = (const bhm_fast_api *)PyCapsule_Import(BHM_FAST_CAPSULE, 0);
    if (api && api->version != BHM_FAST_API_VERSION) {
      PyErr_Format(PyExc_ImportError, "%s has version %d, this loop needs %d", BHM_FAST_CAPSULE,
                   api->version, BHM_FAST_API_VERSION);
      api = NULL;
    }
  }
  return api;
}

/* Swap the fast core (a new reference or NULL); the old one is released after the swap. */
static void swap_fast_core(SampleLoop *self, PyObject *core, const bhm_fast_api *api,
                           double capacity_ah, const uint8_t *health, double discharge_sign) {
  pthread_mutex_lock(&self->fast_mutex);
  PyObject *old = self->fast_core;
  self->fast_core = core;
  self->fast_api = api;
  if (core) {
    self->capacity_ah = capacity_ah;
    memcpy(self->health, health, sizeof self->health);
    self->discharge_sign = discharge_sign;
  }
  pthread_mutex_unlock(&self->fast_mutex);
  Py_XDECREF(old);
}

static PyObject *SampleLoop_set_fast(SampleLoop *self, PyObject *args) {
  PyObject *core;
  double capacity_ah = NAN, discharge_sign = NAN;
  Py_buffer health = {0};
  if (!PyArg_ParseTuple(args, "O|dy*d", &core, &capacity_ah, &health, &discharge_sign))
    return NULL;
  PyObject *result = NULL;
  if (self->kind != KIND_SAMPLE) {
    PyErr_SetString(PyExc_TypeError, "only a SampleLoop has a fast path");
    goto done;
  }
  if (core == Py_None) {
    swap_fast_core(self, NULL, NULL, 0.0, NULL, 0.0);
    result = Py_None;
    Py_INCREF(result);
    goto done;
  }
  const bhm_fast_api *api = fast_api();
  if (!api) goto done;
  if (!PyObject_TypeCheck(core, api->type)) {
    PyErr_Format(PyExc_TypeError, "core must be a %s, got %s", api->type->tp_name,
                 Py_TYPE(core)->tp_name);
    goto done;
  }
  if (!(isfinite(capacity_ah) && capacity_ah > 0)) {
    PyErr_SetString(PyExc_ValueError, "capacity_ah must be a positive number");
    goto done;
  }
  if (!health.buf || health.len != HEALTH_LEVELS * 256 ||
      !(discharge_sign == 1.0 || discharge_sign == -1.0)) {
    PyErr_SetString(PyExc_ValueError,
                    "set_fast needs conversions.fast_path_conversions(): the health table "
                    "(768 bytes) and the discharge sign (+1 or -1)");
    goto done;
  }
  Py_INCREF(core);
  swap_fast_core(self, core, api, capacity_ah, (const uint8_t *)health.buf, discharge_sign);
  result = Py_None;
  Py_INCREF(result);
done:
  if (health.buf) PyBuffer_Release(&health);
  return result;
}

static PyObject *SampleLoop_set_soc_level(SampleLoop *self, PyObject *args) {
  int level;
  double lo, hi;
  if (!PyArg_ParseTuple(args, "idd", &level, &lo, &hi)) return NULL;
  pthread_mutex_lock(&self->fast_mutex);
  self->soc_level = level;
  self->soc_lo = lo;
  self->soc_hi = hi;
  pthread_mutex_unlock(&self->fast_mutex);
  Py_RETURN_NONE;
}

static PyObject *SampleLoop_set_rul_warning(SampleLoop *self, PyObject *args) {
  int level;
  double until;
  if (!PyArg_ParseTuple(args, "id", &level, &until)) return NULL;
  pthread_mutex_lock(&self->fast_mutex);
  self->rul_level = level;
  self->rul_until_s = until;
  pthread_mutex_unlock(&self->fast_mutex);
  Py_RETURN_NONE;
}

static PyObject *SampleLoop_recent(SampleLoop *self, PyObject *Py_UNUSED(ignored)) {
  pthread_mutex_lock(&self->recent_mutex);
  unsigned long long first = self->n_recent_read, end = self->n_recent, lost = 0;
  if (end - first > RECENT_SIZE) {
    lost = end - first - RECENT_SIZE;
    first = end - RECENT_SIZE;
  }
  Py_ssize_t n = (Py_ssize_t)(end - first);
  PyObject *data = PyBytes_FromStringAndSize(NULL, n * (Py_ssize_t)(3 * sizeof(double)));
  if (data) {
    double *out = (double *)PyBytes_AS_STRING(data);
    for (unsigned long long k = first; k < end; ++k, out += 3)
      memcpy(out, self->recent[k % RECENT_SIZE], 3 * sizeof(double));
    self->n_recent_read = end;
  }
  pthread_mutex_unlock(&self->recent_mutex);
  if (!data) return NULL;
  return Py_BuildValue("(NK)", data, lost);
}

static PyObject *SampleLoop_last_fast_time(SampleLoop *self, PyObject *Py_UNUSED(ignored)) {
  pthread_mutex_lock(&self->fast_mutex);
  unsigned long long n = self->n_fast;
  double t = self->last_fast_s;
  pthread_mutex_unlock(&self->fast_mutex);
  if (!n) Py_RETURN_NONE;
  return PyFloat_FromDouble(t);
}

static PyObject *SampleLoop_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
  SampleLoop *self = (SampleLoop *)PyType_GenericNew(type, args, kwds);
  if (self) {
    pthread_mutex_init(&self->mutex, NULL);
    pthread_cond_init(&self->cond, NULL);
    pthread_mutex_init(&self->fast_mutex, NULL);
    pthread_mutex_init(&self->recent_mutex, NULL);
    self->soc_lo = -INFINITY;
    self->soc_hi = INFINITY;
    self->rul_until_s = -INFINITY;
  }
  return (PyObject *)self;
}

static void SampleLoop_dealloc(SampleLoop *self) {
  stop_thread(self);
  release(self);
  swap_fast_core(self, NULL, NULL, 0.0, NULL, 0.0);
  pthread_cond_destroy(&self->cond);
  pthread_mutex_destroy(&self->mutex);
  pthread_mutex_destroy(&self->fast_mutex);
  pthread_mutex_destroy(&self->recent_mutex);
  Py_XDECREF(self->callback);
  Py_TYPE(self)->tp_free((PyObject *)self);
}

static int EstimateLoop_init(SampleLoop *self, PyObject *args, PyObject *kwds) {
  static char *kwlist[] = {"node_pointer", "callback", "input_topic", "input_qos", NULL};
  unsigned long long pointer;
  PyObject *callback, *input_qos;
  const char *input_topic;
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "KOsO", kwlist, &pointer, &callback,
                                   &input_topic, &input_qos))
    return -1;
  if (init_input(self, KIND_ESTIMATE, pointer, callback,
                 ROSIDL_GET_MSG_TYPE_SUPPORT(bhm_msgs, msg, SocEstimate), input_topic, input_qos))
    return -1;
  if (init_waiting(self)) {
    release(self);
    return -1;
  }
  return 0;
}

static PyMethodDef SampleLoop_methods[] = {
    {"start", (PyCFunction)SampleLoop_start, METH_NOARGS, "Start the sample thread."},
    {"close", (PyCFunction)SampleLoop_close, METH_NOARGS,
     "Stop the thread and destroy the subscription and publishers (before the node)."},
    {"counts", (PyCFunction)SampleLoop_counts, METH_NOARGS,
     "Samples taken, samples published, errors, samples through the fast path so far."},
    {"set_fast", (PyCFunction)SampleLoop_set_fast, METH_VARARGS,
     "set_fast(core, capacity_ah, health_table, discharge_sign): samples go to the FastTracker "
     "`core` first (None: none); the table and sign are conversions.fast_path_conversions()."},
    {"set_soc_level", (PyCFunction)SampleLoop_set_soc_level, METH_VARARGS,
     "set_soc_level(level, lo, hi): the node's SOC level, kept while the SOC is in [lo, hi)."},
    {"set_rul_warning", (PyCFunction)SampleLoop_set_rul_warning, METH_VARARGS,
     "set_rul_warning(level, until): the prognoser's warning, until time.monotonic() `until`."},
    {"last_fast_time", (PyCFunction)SampleLoop_last_fast_time, METH_NOARGS,
     "time.monotonic() of the last sample through the fast path, or None."},
    {"recent", (PyCFunction)SampleLoop_recent, METH_NOARGS,
     "(data, lost): the (t, voltage, current) float64 triples of the samples taken since the "
     "last call (bytes, ROS sign) and how many were lost from the buffer before it."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject SampleLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "bhm_nodes.ros._sample_loop.SampleLoop",
    .tp_doc = PyDoc_STR("The estimator's sample subscription and outputs in C (see the module)."),
    .tp_basicsize = sizeof(SampleLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = SampleLoop_new,
    .tp_init = (initproc)SampleLoop_init,
    .tp_dealloc = (destructor)SampleLoop_dealloc,
    .tp_methods = SampleLoop_methods,
};

static PyTypeObject EstimateLoopType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "bhm_nodes.ros._sample_loop.EstimateLoop",
    .tp_doc = PyDoc_STR("A SocEstimate subscription in C whose numbers go to a Python callable: "
                        "EstimateLoop(node_pointer, callback, input_topic, input_qos); callback(sec, nanosec, soc, soc_std, voltage_v, "
                        "current_a, voltage_pred_v, innovation_v, innovation_std_v, "
                        "status, status_message, state, covariance) with tuples of floats."),
    .tp_basicsize = sizeof(SampleLoop),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = SampleLoop_new,
    .tp_init = (initproc)EstimateLoop_init,
    .tp_dealloc = (destructor)SampleLoop_dealloc,
    .tp_methods = SampleLoop_methods,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_sample_loop",
                                    "The estimator's per-sample path through rcl.", -1, NULL};

PyMODINIT_FUNC PyInit__sample_loop(void) {
  if (PyType_Ready(&SampleLoopType) < 0 || PyType_Ready(&EstimateLoopType) < 0) return NULL;
  PyObject *m = PyModule_Create(&module);
  if (!m) return NULL;
  Py_INCREF(&SampleLoopType);
  if (PyModule_AddObject(m, "SampleLoop", (PyObject *)&SampleLoopType) < 0) {
    Py_DECREF(&SampleLoopType);
    Py_DECREF(m);
    return NULL;
  }
  Py_INCREF(&EstimateLoopType);
  if (PyModule_AddObject(m, "EstimateLoop", (PyObject *)&EstimateLoopType) < 0) {
    Py_DECREF(&EstimateLoopType);
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
