# Battery file: the Tattu 6S LiPo of the Tarot T18 octocopter flights in
# ../shared/data/drone_tarot_t18_ardupilot_flights (ArduPilot BAT logs, about 50 A). Nothing here
# is a datasheet value: every number says where it comes from (see the assumptions).
# bench/validate_tarot.py --identify re-derives the model numbers; docs/validation.md gives the figures.
name: tattu_6s_22ah
source: >
  Capacity: the data's README (the source repository's electrochemical model of the "Tattu" pack
  has qMobile = 80387 C = 22.3 Ah, i.e. a Tattu 6S 22000 mAh pack, the usual Tarot T18 battery).
  OCV: paper 000 Table 2 per cell (6th-order polynomial, 25 degC). R0, Rp, Cp: identified on
  flight 1 of the Tarot logs (bench/validate_tarot.py --identify), validated on flights 2 and 3.
assumptions:
  - >-
    Capacity 22 Ah is an ASSUMPTION (the capacity is not logged; the flights use 28-39 % of it and never reach the end of discharge). The rest voltages after landing, read through this OCV curve, imply 17-19 Ah (validate_tarot.py): either the pack delivers less than nominal or the generic OCV curve below is too steep for it; the data cannot tell which.
  - >-
    OCV: paper 000's NMC/graphite drone-cell polynomial (3.353 V at SOC 0, 4.169 V at SOC 1) stands for a generic LiPo cell, scaled to 6 cells in series; the Tattu's own curve is not published. The packs rest at 4.144-4.165 V per cell before take-off, SOC 0.98-1.00 on this curve.
  - >-
    R0 = 21.7 mOhm (pack): -dV/dI regressed over the 32 consecutive samples (10 Hz) of flight 1 whose current moved by more than 4 A; flight 3 gives 22.4 mOhm (102 steps), flight 2 14.5 mOhm (42 steps). ArduPilot's own online estimate (`res`, median in flight) is 26.8, 22.8 and 25.7 mOhm: the same order, slower (it includes part of the polarization).
  - >-
    Rp = 19.25 mOhm, tau = 5.57 s (Cp = 289 F): least-squares fit of flight 1's whole voltage, simulated open loop from the rested first voltage with R0 held; open-loop voltage RMSE 166 mV on flight 1, 209 and 316 mV on flights 2 and 3 (validation). Most of that error is slow (the SOC-OCV relation and a 0.5-0.9 V drop at arming while the logged current stays at 1-2 A), not the fast dynamics. A second, slower branch is not identifiable: at the near-constant in-flight current it is indistinguishable from the OCV, and the 15 s of rest after landing are too short (the fit ran to its bounds). The model is therefore thevenin (1RC).
  - >-
    Limits: v_eod 18.0 V = 3.0 V per cell (the repository's VEOD); v_max 25.2 V = 4.2 V per cell (LiPo full charge); SOC floor 0.2 (paper 001's end of the main operating range).
  - >-
    Filter tuning, derived, not fitted: initial std 0.05 for SOC (a generic OCV curve) and 0.05 V for Up; voltage noise 0.15 V, about 25 mV per cell of model error (as measured for identified models in docs/validation.md) x 6 cells, beside which the power module's noise is small; SOC process noise 2e-6 per second: a 10 % capacity uncertainty at 2.3C drifts the SOC by 6.4e-5 per second, (6.4e-5)^2 x 500 s of flight; Up process noise 2 sigma^2 / tau = 1.5e-3 V^2/s with sigma = 10 % of Rp x 50 A; current noise 0.5 A (a Hall power module; the logged current integrates to within 1 mAh of ArduPilot's own counter).
pack:
  series: 6
  parallel: 1
capacity_ah: 22.0         # pack (assumption, see above)
coulombic_efficiency: 1.0
model:
  type: thevenin
  level: pack
  r0_ohm: 0.0217          # current steps of flight 1
  r1_ohm: 0.01925         # least squares on flight 1 (R0 held)
  c1_f: 289.0             # tau = r1 * c1 = 5.57 s
ocv:
  type: polynomial
  level: cell
  coefficients: [3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319]   # paper 000 Table 2
limits:
  v_eod_v: 18.0
  v_max_v: 25.2
  soc_floor: 0.2
filter:
  initial_std: [0.05, 0.05]                 # soc (fraction), v1_v (V)
  process_noise_density: [2.0e-6, 1.5e-3]  # soc^2/s, V^2/s (see assumptions)
  voltage_noise_std_v: 0.15
  current_noise_std_a: 0.5
