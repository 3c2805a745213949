# Battery file: one powertrain battery of NASA's Edge-540T electric aircraft (paper 002, Quach,
# Bole, Daigle et al., "Battery charge depletion prediction on an electric aircraft"): a 5-cell
# LiPo pack (two parallel strings of five 3900 mAh cells, 7.8 Ah, 21 V full), modelled by the
# 3-capacitor equivalent circuit of paper 002 Table 1 with corrected dynamics
# (docs/equations.md, NASA Edge-540T circuit).
name: paper002_edge540t_5s2p
source: >
  Paper 002: section 3.1 (each battery: two sets of five series-connected 4.2 V 3900 mAh LiPo
  pouch cells wired in parallel, 7800 mAh, 21 V when full), Table 1 (circuit parameters),
  eqs 1-4 and 7 (SOC, Cb, Ccp, Rcp, terminal voltage), section 3.3 (cut-off 17 V).
assumptions:
  - >-
    Table 1 values are per battery, i.e. for one 5S2P pack, not per cell: qmax = 2.88e4 C is 8.0 Ah, the pack's 7.8 Ah rating, and qmax/Cb(1) = 20.1 V, about the 21 V of a full 5-cell pack. They are therefore entered at model level pack.
  - >-
    The dynamics are those of docs/equations.md, NASA Edge-540T circuit (Daigle et al.; the structure of NASA ProgPy's BatteryCircuit), not the garbled matrix printed as eq 6 of paper 002: ib = i + v/Rp, dqb/dt = -ib, dqcp/dt = ib - Vcp/Rcp, dqcs/dt = ib - Vcs/Rs.
  - >-
    Rp (parasitic self-discharge resistance) is not given in the paper: 1e4 Ohm is ProgPy's default for BatteryCircuit. It draws about 2 mA at 20 V and does not matter over a flight.
  - >-
    Units not printed in Table 1 are taken as SI: Rs = 2.77e-2 Ohm, Rcp1 = 8.45 Ohm; Rcp2 = -61.9 and Ccp2 = -0.73 are exponents on SOC (dimensionless; the table's "F" on Ccp2 is a typo).
  - >-
    The capacity is Cmax = 2.85e4 C = 7.92 Ah (the charge between SOC 1 and SOC 0 of eq 1), so no capacity_ah is given. The model is identified on SOC 0..1 only; outside it its SOC functions are held at their end values (Cb of Table 1 would reach zero at SOC -0.012).
  - >-
    Limits: the cut-off is 17 V per battery (section 3.3: the experiment is stopped when the battery voltages drop below 17 V; each battery is one 5-cell pack, 3.4 V per cell); v_max 21.0 V (4.2 V per cell, section 3.1); no SOC floor (paper 002 ends a discharge at the voltage knee only).
  - >-
    Filter tuning (paper 002 says only that its UKF noises are small): initial std 1425 C for qb (SOC 0.05 of Cmax), 80 C for qcp (0.05 V at Ccp(1) = 1588 F) and 4.5 C for qcs (0.05 V at Cs = 89.3 F); process noise 16.2 C^2/s for qb (2e-8 per second in SOC, paper 000 eq 15, times Cmax^2), 250 C^2/s for qcp and 0.8 C^2/s for qcs (1e-4 V^2/s at Ccp(1) and Cs); voltage noise 0.05 V; current noise 0.2 A.
pack:
  series: 5
  parallel: 2
model:
  type: nasa_circuit
  level: pack            # Table 1 is per 5S2P battery
  qmax_c: 2.88e+4        # maximum charge in Cb, C
  cmax_c: 2.85e+4        # charge drawn from SOC 1 to SOC 0, C
  ccb0_f: 19.4           # Cb = ccb0 + ccb1 s + ccb2 s^2 + ccb3 s^3 (eq 2), F
  ccb1_f: 1576.0
  ccb2_f: 41.7
  ccb3_f: -203.0
  rs_ohm: 2.77e-2
  cs_f: 89.3             # Rs Cs = 2.47 s
  rcp0_ohm: 1.60e-3      # Rcp = rcp0 + rcp1 exp(rcp2 s) (eq 4)
  rcp1_ohm: 8.45
  rcp2: -61.9
  ccp0_f: 2689.0         # Ccp = ccp0 + ccp1 exp(ccp2 s) (eq 3); Rcp Ccp = 2.5 s at SOC 1
  ccp1_f: -2285.0
  ccp2: -0.73
  rp_ohm: 1.0e+4         # NOT in the paper: ProgPy's default
limits:
  v_eod_v: 17.0
  v_max_v: 21.0
  soc_floor: 0.0
filter:
  initial_std: [1425.0, 80.0, 4.5]               # qb_c, qcp_c, qcs_c (C)
  process_noise_density: [16.2, 250.0, 0.8]      # C^2/s
  voltage_noise_std_v: 0.05
  current_noise_std_a: 0.2
