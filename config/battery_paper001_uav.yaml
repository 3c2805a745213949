# Battery file: paper 001's model battery of a multirotor UAV ("Comparative evaluation ... load-
# dependent SOC and EOD of a multirotor UAV battery"): 7 cells in series x 8 in parallel, dual
# polarization (2RC) model. Two inputs are NOT in the paper (R1 and the OCV curve): see the
# assumptions, which say where every number comes from.
name: paper001_uav_7s8p
source: >
  Paper 001: Table 1 (model battery: 7 cells per battery, 8 batteries in parallel, 4.18 Ah and
  3.30 V per cell, 33.4 Ah, 23.1 V, 771.54 Wh), Table 2 (Ri = 0.044 Ohm, R2 = 0.0253 Ohm,
  tau1 = 668 s, tau2 = 270 s, averages over 20-80 % SOC), section 2.5 (EOD at SOC 20 %).
  OCV shape: Oxford Brookes BTC LG INR18650HG2 C/25 pseudo-OCV discharge at 25 degC
  (github.com/HVES-Battery-Testing-Consortium/LG-HG2, Data/Round1/LG_HG2/Package 1/
  210328_FSD_PseuOCV_LGHG2_1_25C), rescaled by scripts/derive_paper001_ocv.py.
assumptions:
  - >-
    Table 2 is taken as per-cell values (the identification of section 2.4 is a pulse test on the battery model's cell, the MathWorks lithium cell of Table 1) and scaled to the 7S8P pack by the loader: R x 7/8, C x 8/7, time constants unchanged, so the pack has Ri = 38.5 mOhm. Read as whole-pack values, Ri would be 44 mOhm (14 % more); read as values of one 7S battery of Table 1, the pack would have 5.5 mOhm, i.e. 6.3 mOhm per 4.18 Ah cell, which is implausibly low for such a cell at 16.6 degC.
  - >-
    R1 is missing from the paper. R1 = R2 = 0.0253 Ohm per cell is assumed, so that the two branches are of the same order, as Fig. 9B and the text ("R_i, R_1, and R_2 are relatively constant") suggest. It could not be identified from the LG HG2 HPPC rests instead: with the paper's time constants held fixed, least-squares fits of the 30 min relaxations (25 degC, 20-80 % SOC) give R1 of either sign (ill-conditioned); with time constants fitted jointly (best about 500 s and 80 s) the slow/fast resistance ratio has a median of 1.3 and scatters from 0.4 to 22. Replace R1 with an identified value (bhm-identify --model rc2) when a real pulse test of the cell is available.
  - >-
    C1 = tau1/R1 = 668 s / 0.0253 Ohm = 26403 F and C2 = tau2/R2 = 270 s / 0.0253 Ohm = 10672 F per cell (Table 2 gives time constants, not capacitances). The parameters are constants (the paper averages them over 20-80 % SOC), so model.soc is omitted.
  - >-
    OCV: the paper's curve is only a figure (Fig. 9A). The table below is the C/25 discharge of LG HG2 cell 1 at 25 degC (SOC counted from the full charge by the cycler's Ah counter and normalized by that discharge's 2.8555 Ah; the rested 4.183 V at SOC 1), multiplied by 0.89622 so that its mean over SOC is the 3.30 V nominal cell voltage of Table 1, which gives the pack 23.1 V nominal and 771.5 Wh as Table 1. HG2 is an NMC cell; the multiplication keeps its shape, not its absolute voltages (2.24 V at SOC 0, 3.75 V at SOC 1 after scaling). The discharge branch is used because paper 001 also takes V0 from rests after discharge steps; it lies 10-60 mV (unscaled) below the 30 min HPPC rest voltages of HG2 cell 2 between 18 % and 93 % SOC (hysteresis and the C/25 drop), small beside the rescaling. The linear table stays within 8.5 mV (unscaled) of the measured curve.
  - >-
    Capacity 4.18 Ah per cell x 8 = 33.44 Ah for the pack (Table 1 rounds it to 33.40 Ah); coulombic efficiency 1 (not given).
  - >-
    Limits: EOD is the SOC floor of 20 % (paper 001, section 2.5). The voltage limit 14.0 V (2.0 V per cell) is a safety floor only, set below the about 15 V this model shows under the 86.6 A mean current of the delivery mission at 20 % SOC, so that the SOC floor, as in the paper, ends the discharge; the paper gives no voltage cut-off. v_max 26.3 V is above 7 x 3.749 V, the OCV at SOC 1.
  - >-
    Filter tuning (the paper gives none), each number derived, none fitted to a mission: initial std 0.05 for SOC (paper 001 starts the truth at 95 % and the filters at 100 %) and 0.05 V per polarization voltage. Voltage noise 0.2 V: the sensor's few tens of mV plus the model's own voltage error, about 25 mV per cell for an identified 2RC model under drone loads (bhm-identify on the real LG HG2, docs/validation.md), x 7 cells; with 0.05 V (the sensor alone) the EKF trusts its first linearization at the steep top of the OCV table and keeps 2.6 % of paper 001's 5 % initial error on the delivery mission (1.3 % with 0.2 V). SOC process noise 3e-7 per second: a 3 % capacity error at a 2C drone current drifts the SOC by 1.75e-5 per second, (1.75e-5)^2 x 1000 s of flight. Polarization process noise 2 sigma^2 / tau per branch (a random walk that stays within sigma over the branch's time constant), with sigma = 10 % of Rj x 67 A (2C) = 0.148 V: 6.6e-5 V^2/s (tau1 668 s) and 1.6e-4 V^2/s (tau2 270 s). Current noise 0.5 A (0.5 % of a 100 A Hall sensor). bench/validate_paper001.py measures the result (docs/validation.md).
pack:
  series: 7
  parallel: 8
capacity_ah: 4.18         # per cell (Table 1); x 8 in parallel = 33.44 Ah for the pack
capacity_level: cell
coulombic_efficiency: 1.0
model:
  type: rc2
  level: cell             # Table 2 taken per cell; the loader scales to the 7S8P pack
  r0_ohm: 0.044           # Ri, Table 2
  r1_ohm: 0.0253          # NOT in the paper: assumed = R2 (see assumptions)
  c1_f: 26403.16          # tau1 / R1 = 668 s / 0.0253 Ohm
  r2_ohm: 0.0253          # Table 2
  c2_f: 10671.94          # tau2 / R2 = 270 s / 0.0253 Ohm
ocv:
  type: table
  level: cell             # scaled by the 7 cells in series
  soc: [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45,
        0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 0.975, 0.99, 1.0]
  voltage_v: [2.2406, 2.4113, 2.5396, 2.6222, 2.681, 2.7264, 2.8092, 2.8829, 3.0107, 3.0941,
              3.1246, 3.1786, 3.2232, 3.2552, 3.2846, 3.3206, 3.3629, 3.4081, 3.4647, 3.5053,
              3.5455, 3.5929, 3.6355, 3.656, 3.6763, 3.6979, 3.7208, 3.7489]
limits:
  v_eod_v: 14.0
  v_max_v: 26.3
  soc_floor: 0.2
filter:
  initial_std: [0.05, 0.05, 0.05]                   # soc (fraction), v1_v (V), v2_v (V)
  process_noise_density: [3.0e-7, 6.6e-5, 1.6e-4]  # soc^2/s, V^2/s, V^2/s (see assumptions)
  voltage_noise_std_v: 0.2                          # sensor + model error (see assumptions)
  current_noise_std_a: 0.5
