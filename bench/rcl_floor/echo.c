/* The floor of a compiled node (a measurement, not product code): BatteryState in, SocEstimate
 * out, through rcl (the C client library under rclpy) with a stand-in filter (Coulomb counting).
 * `make bench-rcl-floor` builds it and runs bench/latency.py with it in place of `estimator`:
 * what DDS and rcl cost per sample when no Python runs. */
#include <stdio.h>
#include <rcl/rcl.h>
#include <rcl/error_handling.h>
#include <rmw/qos_profiles.h>
#include <rosidl_runtime_c/string_functions.h>
#include <sensor_msgs/msg/battery_state.h>
#include <bhm_msgs/msg/soc_estimate.h>

#define CHECK(x) do { rcl_ret_t r_ = (x); if (r_ != RCL_RET_OK) { \
  fprintf(stderr, "%s failed: %s\n", #x, rcl_get_error_string().str); return 1; } } while (0)

int main(int argc, char **argv) {
  rcl_allocator_t alloc = rcl_get_default_allocator();
  rcl_init_options_t init_options = rcl_get_zero_initialized_init_options();
  CHECK(rcl_init_options_init(&init_options, alloc));
  rcl_context_t context = rcl_get_zero_initialized_context();
  CHECK(rcl_init(argc, (const char **)argv, &init_options, &context));
  rcl_node_t node = rcl_get_zero_initialized_node();
  rcl_node_options_t node_options = rcl_node_get_default_options();
  CHECK(rcl_node_init(&node, "estimator", "", &context, &node_options));

  rcl_subscription_t sub = rcl_get_zero_initialized_subscription();
  rcl_subscription_options_t sub_options = rcl_subscription_get_default_options();
  sub_options.qos = rmw_qos_profile_sensor_data;
  sub_options.qos.depth = 1000;
  CHECK(rcl_subscription_init(&sub, &node, ROSIDL_GET_MSG_TYPE_SUPPORT(sensor_msgs, msg, BatteryState),
                              "battery/state", &sub_options));
  rcl_publisher_t pub = rcl_get_zero_initialized_publisher();
  rcl_publisher_options_t pub_options = rcl_publisher_get_default_options();
  pub_options.qos = rmw_qos_profile_default;
  pub_options.qos.depth = 50;
  pub_options.qos.durability = RMW_QOS_POLICY_DURABILITY_TRANSIENT_LOCAL;
  CHECK(rcl_publisher_init(&pub, &node, ROSIDL_GET_MSG_TYPE_SUPPORT(bhm_msgs, msg, SocEstimate),
                           "bhm/soc", &pub_options));

  rcl_wait_set_t ws = rcl_get_zero_initialized_wait_set();
  CHECK(rcl_wait_set_init(&ws, 1, 0, 0, 0, 0, 0, &context, alloc));
  sensor_msgs__msg__BatteryState in;
  sensor_msgs__msg__BatteryState__init(&in);
  bhm_msgs__msg__SocEstimate out;
  bhm_msgs__msg__SocEstimate__init(&out);
  rosidl_runtime_c__String__assign(&out.model, "thevenin");
  rosidl_runtime_c__String__assign(&out.estimator, "ekf");
  double soc = 0.9;
  while (rcl_context_is_valid(&context)) {
    CHECK(rcl_wait_set_clear(&ws));
    CHECK(rcl_wait_set_add_subscription(&ws, &sub, NULL));
    rcl_ret_t ret = rcl_wait(&ws, RCL_MS_TO_NS(500));
    if (ret == RCL_RET_TIMEOUT) continue;
    for (;;) {
      rmw_message_info_t info;
      ret = rcl_take(&sub, &in, &info, NULL);
      if (ret != RCL_RET_OK) break;
      /* a stand-in for the filter: Coulomb counting at 400 Hz */
      soc -= (double)(-in.current) * 0.0025 / (6.0 * 3600.0);
      out.header.stamp = in.header.stamp;
      out.soc = soc;
      out.voltage_v = in.voltage;
      out.current_a = in.current;
      CHECK(rcl_publish(&pub, &out, NULL));
    }
  }
  return 0;
}
