# Battery file: paper 000's drone pack (Anoune et al., "Performance enhancement of drone LiB SoC
# using EKF"), the default battery of the estimator and prognoser.
name: paper000_6s_6ah
source: >
  Anoune et al. (paper 000): Table 1 (6S, 6000 mAh, NMC, 22.2 V nominal), Table 2 (OCV polynomial,
  per cell, 25 degC), Table 3 (R0, Rp, Cp at 25 degC), eq 15 (EKF tuning, adapted below).
assumptions:
  - >-
    Table 3's R0, Rp, Cp are taken as values for the whole 6S pack, not per cell (70 mOhm per cell would sag each cell by about 2 V at a 5C drone current).
  - >-
    The OCV polynomial of Table 2 is per cell (3.353 V at SOC 0, 4.169 V at SOC 1) and is scaled by the 6 cells in series.
  - >-
    Coulombic efficiency 1 (not given in the paper).
  - >-
    Cut-off 18.6 V = 3.1 V per cell under load, within the usual 3.0-3.3 V per cell LiPo end-of-discharge settings (the paper gives none); SOC floor 0.2, the lower end of the main operating range of paper 001 (the prognoser stops at whichever of the two comes first).
  - >-
    Filter tuning: the process noise is eq 15's Q = diag(2e-8, 5e-3) taken as a variance per second (the paper's step is unstated), so it holds at any sample rate; the initial std is 0.05 per state instead of eq 15's P0 = diag(0.1, 0.1); the measurement noise is 0.05 V (a typical drone power module) instead of eq 15's R = 0.2 V^2; the current-sensor noise 0.3 A adds to the SOC variance.
pack:
  series: 6
  parallel: 1
capacity_ah: 6.0          # pack, nominal
coulombic_efficiency: 1.0
model:
  type: thevenin
  level: pack             # parameters below are for the pack
  r0_ohm: 0.0703
  r1_ohm: 0.0481
  c1_f: 750.6747          # tau = r1 * c1 = 36.1 s
ocv:
  type: polynomial
  level: cell
  coefficients: [3.353, 2.478, -9.902, 19.01, -14.44, 2.351, 1.319]   # k0 .. k6
limits:
  v_eod_v: 18.6
  v_max_v: 25.2
  soc_floor: 0.2
filter:
  initial_std: [0.05, 0.05]                 # soc (fraction), v1_v (V)
  process_noise_density: [2.0e-8, 5.0e-3]  # soc^2/s, V^2/s (eq 15 values, taken per second)
  voltage_noise_std_v: 0.05
  current_noise_std_a: 0.3
