/* The latency bench's receiver in C (bench/latency.py --receiver c): subscribes the SocEstimate
 * topics given on the command line (reliable, volatile, as a ground station would), takes every
 * message serialized with its MessageInfo and keeps, per message, the header stamp (read from
 * the CDR bytes), the DDS source and received timestamps and the wall clock at the take.
 *
 *   receiver OUT.tsv TOPIC [TOPIC ...]
 *
 * Prints `matched` once every topic has a publisher; on SIGINT or SIGTERM writes one line per
 * message to OUT.tsv (`topic_index stamp_ns source_ns received_ns taken_ns`), prints
 * `done N ODD` (ODD: messages whose header could not be read) and exits. The Python receiver costs about as much CPU per message as an estimator; this one
 * leaves the cores to what is measured. */
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <rcl/rcl.h>
#include <rcl/error_handling.h>
#include <rmw/qos_profiles.h>
#include <bhm_msgs/msg/soc_estimate.h>

#define CHECK(x) do { rcl_ret_t r_ = (x); if (r_ != RCL_RET_OK) { \
  fprintf(stderr, "error: %s failed: %s\n", #x, rcl_get_error_string().str); return 1; } } while (0)

typedef struct { int32_t topic; int64_t stamp, source, received, taken; } Row;

static volatile sig_atomic_t stop = 0;
static void on_signal(int signum) { (void)signum; stop = 1; }

static int64_t now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_REALTIME, &t);
  return (int64_t)t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv) {
  if (argc < 3) {
    fprintf(stderr, "usage: %s OUT.tsv TOPIC [TOPIC ...]\n", argv[0]);
    return 2;
  }
  const char *out_path = argv[1];
  int n = argc - 2;
  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);
  rcl_allocator_t alloc = rcl_get_default_allocator();
  rcl_init_options_t init_options = rcl_get_zero_initialized_init_options();
  CHECK(rcl_init_options_init(&init_options, alloc));
  rcl_context_t context = rcl_get_zero_initialized_context();
  CHECK(rcl_init(0, NULL, &init_options, &context));
  rcl_node_t node = rcl_get_zero_initialized_node();
  rcl_node_options_t node_options = rcl_node_get_default_options();
  CHECK(rcl_node_init(&node, "latency_receiver", "", &context, &node_options));
  rcl_subscription_t *subs = calloc((size_t)n, sizeof *subs);
  for (int k = 0; k < n; ++k) {
    rcl_subscription_options_t options = rcl_subscription_get_default_options();
    options.qos = rmw_qos_profile_default;   /* reliable, volatile */
    options.qos.depth = 2000;
    subs[k] = rcl_get_zero_initialized_subscription();
    CHECK(rcl_subscription_init(&subs[k], &node,
                                ROSIDL_GET_MSG_TYPE_SUPPORT(bhm_msgs, msg, SocEstimate),
                                argv[2 + k], &options));
  }
  rcl_wait_set_t ws = rcl_get_zero_initialized_wait_set();
  CHECK(rcl_wait_set_init(&ws, (size_t)n, 0, 0, 0, 0, 0, &context, alloc));
  rcl_serialized_message_t msg = rmw_get_zero_initialized_serialized_message();
  CHECK(rmw_serialized_message_init(&msg, 1024, &alloc));
  size_t capacity = 1 << 16, count = 0;
  Row *rows = malloc(capacity * sizeof *rows);
  int matched_all = 0;
  long odd = 0;
  while (!stop) {
    if (!matched_all) {
      int matched = 1;
      for (int k = 0; k < n; ++k) {
        size_t publishers = 0;
        CHECK(rcl_subscription_get_publisher_count(&subs[k], &publishers));
        matched &= publishers > 0;
      }
      if (matched) {
        matched_all = 1;
        printf("matched\n");
        fflush(stdout);
      }
    }
    CHECK(rcl_wait_set_clear(&ws));
    for (int k = 0; k < n; ++k) CHECK(rcl_wait_set_add_subscription(&ws, &subs[k], NULL));
    rcl_ret_t ret = rcl_wait(&ws, RCL_MS_TO_NS(100));
    if (ret == RCL_RET_TIMEOUT || stop) continue;
    if (ret != RCL_RET_OK) {
      fprintf(stderr, "error: rcl_wait: %s\n", rcl_get_error_string().str);
      return 1;
    }
    for (int k = 0; k < n; ++k) {
      if (!ws.subscriptions[k]) continue;
      for (;;) {
        rmw_message_info_t info;
        ret = rcl_take_serialized_message(&subs[k], &msg, &info, NULL);
        if (ret != RCL_RET_OK) break;
        int64_t taken = now_ns();
        /* CDR: 4 bytes of encapsulation (0x00 0x01: little endian), then Header.stamp. */
        if (msg.buffer_length < 12 || msg.buffer[1] != 1) {
          odd++;
          continue;
        }
        int32_t sec;
        uint32_t nanosec;
        memcpy(&sec, msg.buffer + 4, 4);
        memcpy(&nanosec, msg.buffer + 8, 4);
        if (count == capacity) {
          capacity *= 2;
          rows = realloc(rows, capacity * sizeof *rows);
          if (!rows) return 1;
        }
        rows[count++] = (Row){k, (int64_t)sec * 1000000000LL + nanosec, info.source_timestamp,
                              info.received_timestamp, taken};
      }
      rcl_reset_error();
    }
  }
  FILE *out = fopen(out_path, "w");
  if (!out) {
    perror(out_path);
    return 1;
  }
  for (size_t j = 0; j < count; ++j)
    fprintf(out, "%d %lld %lld %lld %lld\n", rows[j].topic, (long long)rows[j].stamp,
            (long long)rows[j].source, (long long)rows[j].received, (long long)rows[j].taken);
  fclose(out);
  printf("done %zu %ld\n", count, odd);
  fflush(stdout);
  return 0;
}
