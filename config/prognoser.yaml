# Parameters of prognoser (ROS 2 params-file format).
/**:
  ros__parameters:
    battery_file: ''
    methods: [unscented, voltage_sim_mean_power, soc_slope_ema]   # the first drives warnings
    flight_plan: ''               # flight plan (docs/formats.md); '' = the recent mean power
    plan_start_stamp_s: -1.0      # stamp of the plan's t = 0; -1 = the first estimate
    load_uncertainty: 0.3         # future load x U(1 - u, 1 + u) without a plan
    max_dt_s: 10.0                # longest adaptive step of unscented / monte_carlo
    mc_samples: 200
    period_s: 10.0                # in message-stamp time
    horizon_s: 3600.0
    sim_dt_s: 1.0
    load_window_s: 100.0          # mean-power window of the load forecast
    ema_tau_s: 30.0               # SOC-slope moving average
    v_eod_v: -1.0                 # -1 = the battery file's cut-off
    soc_floor: -1.0               # -1 = the battery file's floor
    battery_id: ''
    diagnostics_period_s: 1.0
    # Warnings (also on the estimator: a '/**' params file shared by both sets them once).
    soc_warn: 0.25
    soc_critical: 0.15
    soc_hysteresis: 0.02
    rul_reserve_s: 0.0            # time needed after turning back (return home, land), s
    rul_warn_s: 120.0             # margins over the reserve
    rul_critical_s: 60.0
    rul_hysteresis_s: 10.0
    rul_statistic: lower          # lower (bound) | mean
    sample_path: rcl              # rcl: bhm/soc taken through the C extension; or rclpy
    nice: 10                      # run at niceness >= 10: predictions yield to the estimators
