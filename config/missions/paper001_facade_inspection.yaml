# Flight plan: paper 001's facade-inspection mission (section 2.2, after Suwe et al. 2022) for
# the reference UAV of paper 001 section 2.1, a 10 kg hexacopter of the DJI Matrice 600 Pro
# class carrying 1.6 kg of camera equipment. Leg powers come from the drone energy model of
# drone energy model (docs/equations.md): momentum theory for climb, hover and descent, paper 000
# eq 1 for the inspection flight (floored at the hover power). Whole vehicle on paper 001's
# whole pack (config/battery_paper001_uav.yaml), so power_share is 1.
name: paper001_facade_inspection
source: >
  Paper 001 section 2.2: a five-storey building 15 m high, 50 m x 50 m, inspected floor by floor;
  climb to 1.5 m, hover 5 s, fly around the building at 3.5 m from the facade, hover 5 s, climb
  3 m, hover 5 s, and so on to the fifth floor, then back to the ground; 619 s in all; 1.6 kg
  camera. Reference UAV (section 2.1): 10 kg, six rotors. Energy model: paper 000 section 2.1
  (eq 1, r = 3, eta = 0.5, P_elec = 0.1 kW) and momentum theory (docs/equations.md, Flight plans).
assumptions:
  - >-
    Inspection speed 2 m/s, not the "2 km/h" printed in paper 001: one lap at
    3.5 m from the facade is 4 x 50 m + 2 pi 3.5 m = 222.0 m (constant distance, rounded
    corners), 400 s at 2 km/h, so five laps alone would take 2000 s against the paper's 619 s
    for the whole mission. At 2 m/s the five laps take 555.0 s, which with the 45 s of hovers
    leaves 19.0 s for the 27 m of climb and descent: consistent.
  - >-
    Vertical speed 1.42 m/s up and down, derived from the paper's 619 s as above (1.5 m, 4 x 3 m
    up, 13.5 m down). Accelerations are not modelled (each leg is a constant power).
  - >-
    Rotors: six of 21 in (0.5334 m), the Matrice 600 Pro's propellers (manufacturer's data, not
    in the paper); sea-level air. eta = 0.5, r = 3 and electronics 100 W from paper 000; paper
    001 gives no drivetrain data.
  - >-
    Inspection flight: eq 1 gives 250.4 W at 7.2 km/h for 11.6 kg, almost only P_elec; a
    multirotor at 2 m/s needs about its hover power, 1438.9 W, so cruise_min_hover_fraction 1.0.
    Descent at the hover power (vortex-ring state).
  - >-
    Check against paper 001 (simulated on config/battery_paper001_uav.yaml from SOC 0.95, 0.1 s
    steps, power solved for current at every step; tests/unit/test_flight_plan.py repeats it):
    mean power 1442 W; mean current 69.4 A against the paper's 79.24 A (-12.4 %); end SOC 59.3 %
    against 54.06 %. With eq 1 as printed (no floor) it would be 15.7 A. An effective eta of
    0.45 (every leg x 1.10, mean power 1586 W) reproduces the paper's mean current and then ends
    at SOC 54.3 % (paper 54.06 %). The plan's uncertainty (+/-30 %) covers the gap.
  - >-
    After the mission the last leg's load (the hover power) is kept until EOD: the EOD "had it
    kept flying". Paper 001's corrected EOD reference (1133.8 s) assumes its mean current held.
vehicle:
  mass_kg: 10.0                  # paper 001 section 2.1
  rotor_count: 6
  rotor_diameter_m: 0.5334       # 21 in, Matrice 600 Pro (assumption, see above)
  efficiency: 0.5                # paper 000
  lift_to_drag: 3.0              # paper 000
  electronics_w: 100.0           # paper 000
  cruise_min_hover_fraction: 1.0
uncertainty: 0.3                 # paper 002
after_last_leg: repeat
legs:
  - {name: climb_f1, height_m: 1.5,
     energy_model: {mode: climb, climb_rate_mps: 1.42, payload_kg: 1.6}}
  - {name: hover_f1, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: lap_f1, distance_km: 0.22199,
     energy_model: {mode: cruise, speed_mps: 2.0, payload_kg: 1.6}}
  - {name: hover_f1_end, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: climb_f2, height_m: 3.0,
     energy_model: {mode: climb, climb_rate_mps: 1.42, payload_kg: 1.6}}
  - {name: hover_f2, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: lap_f2, distance_km: 0.22199,
     energy_model: {mode: cruise, speed_mps: 2.0, payload_kg: 1.6}}
  - {name: hover_f2_end, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: climb_f3, height_m: 3.0,
     energy_model: {mode: climb, climb_rate_mps: 1.42, payload_kg: 1.6}}
  - {name: hover_f3, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: lap_f3, distance_km: 0.22199,
     energy_model: {mode: cruise, speed_mps: 2.0, payload_kg: 1.6}}
  - {name: hover_f3_end, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: climb_f4, height_m: 3.0,
     energy_model: {mode: climb, climb_rate_mps: 1.42, payload_kg: 1.6}}
  - {name: hover_f4, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: lap_f4, distance_km: 0.22199,
     energy_model: {mode: cruise, speed_mps: 2.0, payload_kg: 1.6}}
  - {name: hover_f4_end, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: climb_f5, height_m: 3.0,
     energy_model: {mode: climb, climb_rate_mps: 1.42, payload_kg: 1.6}}
  - {name: hover_f5, duration_s: 5.0, energy_model: {mode: hover, payload_kg: 1.6}}
  - {name: lap_f5, distance_km: 0.22199,
     energy_model: {mode: cruise, speed_mps: 2.0, payload_kg: 1.6}}
  - {name: descend, height_m: 13.5,
     energy_model: {mode: descend, descent_rate_mps: 1.42, payload_kg: 1.6}}
