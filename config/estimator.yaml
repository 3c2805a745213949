# Parameters of estimator (ROS 2 params-file format).
/**:
  ros__parameters:
    battery_file: ''              # '' = the packaged paper-000 6S 6 Ah preset
    estimator: ekf                # cc | ekf | ukf | ekf_joint | ukf_joint (SOC + resistance)
    initial_soc: -1.0             # -1 = from the first voltage (rested, or settled under load)
    battery_id: ''                # '' = the namespace
    max_gap_s: 5.0
    max_c_rate: 200.0             # currents above this x capacity are refused (A per Ah)
    max_jump_s: 600.0             # stamps further ahead are refused (a steady run re-anchors)
    relax_s: 300.0                # after a longer gap, restart from the voltage
    silence_timeout_s: 3.0
    diagnostics_period_s: 1.0
    soc_warn: 0.25
    soc_critical: 0.15
    soc_hysteresis: 0.02
    eod_timeout_s: 60.0           # the prognoser's warning counts this long (wall time)
    sample_path: rcl              # rcl: samples in, estimates out through the C extension; or rclpy
    executor: single_threaded     # or events: rclpy's C++ EventsExecutor (for sample_path rclpy)
