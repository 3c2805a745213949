# bhm-launch description: an aircraft with two batteries (/b1, /b2), one estimator and one
# prognoser per battery, and the aircraft-level summary on /bhm/aircraft/eod.
# Both replay the sample flight; b2's prognoser uses a higher cut-off (19.5 V), so it runs out
# first and limits the aircraft.
# The estimators use rclpy's C++ EventsExecutor (half the CPU per sample of the default one), so
# the whole graph keeps up at 200 samples/s per battery on one loaded core.
#   bhm-launch config/launch_two_batteries.yaml --set recorder.output=runs/two
nodes:
  - {name: estimator, executable: estimator, namespace: /b1, parameters: [{executor: events}]}
  - {name: prognoser, executable: prognoser, namespace: /b1, parameters: [{period_s: 20.0}]}
  - {name: estimator, executable: estimator, namespace: /b2, parameters: [{executor: events}]}
  - name: prognoser
    executable: prognoser
    namespace: /b2
    parameters: [{period_s: 20.0, v_eod_v: 19.5}]
  - name: aircraft_summary
    executable: aircraft_summary
    # The two replays here are separate processes, so their stamps drift apart by up to a few
    # seconds of wall time (x rate); on an aircraft all batteries share one clock.
    parameters: [{batteries: [/b1, /b2], stale_after_s: 300.0}]
  - name: recorder
    executable: recorder
    parameters: [{output: runs/two_batteries}]
    stop_last: true
  - name: replay
    executable: sensor_replay
    namespace: /b1
    parameters: [{file: '${share}/bags/sample_flight', rate: 40.0, wait_for_subscribers: 2,
                  start_delay_s: 1.5}]
    on_exit: shutdown
  - name: replay
    executable: sensor_replay
    namespace: /b2
    parameters: [{file: '${share}/bags/sample_flight', rate: 40.0, wait_for_subscribers: 2,
                  start_delay_s: 1.5}]
    on_exit: ignore
