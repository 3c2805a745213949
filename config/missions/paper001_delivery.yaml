# Flight plan: paper 001's delivery mission (section 2.2, after Suwe et al. 2022) for the
# reference UAV of paper 001 section 2.1, a 10 kg hexacopter of the DJI Matrice 600 Pro class.
# Leg powers come from the drone energy model (docs/equations.md): momentum
# theory for climb, hover and descent, paper 000 eq 1 for cruise (floored at the hover power).
# The powers are those of the whole vehicle, drawn from paper 001's whole pack
# (config/battery_paper001_uav.yaml, 7S8P, 33.4 Ah), so power_share is 1.
name: paper001_delivery
source: >
  Paper 001 section 2.2: climb to 120 m, hover 10 s, cruise at 12 m/s for 5 km with a 2 kg
  package, hover 10 s, descend and land; return the same way without the package. 10 km of
  horizontal flight, 1006.2 s in all. Reference UAV (section 2.1): 10 kg, six rotors.
  Energy model: paper 000 section 2.1 (eq 1, its r = 3, eta = 0.5, P_elec = 0.1 kW) and
  momentum theory (docs/equations.md, Flight plans).
assumptions:
  - >-
    Rotors: six of 21 in (0.5334 m), the propellers of the DJI Matrice 600 Pro (manufacturer's
    data, not in the paper); disk area 1.341 m^2; sea-level air, 1.225 kg/m^3.
  - >-
    eta = 0.5 (paper 000's "motor and propeller power transfer efficiency"), lift-to-drag r = 3
    (paper 000, "pessimistic"), electronics 100 W (paper 000's P_elec = 0.1 kW): paper 001 gives
    no drivetrain data.
  - >-
    Vertical speed 3.61 m/s up and down, derived from the paper's times: 1006.2 s minus
    10 km at 12 m/s (833.3 s) minus four 10 s hovers leaves 132.9 s for 4 x 120 m of climb and
    descent. Accelerations are not modelled (each leg is a constant power).
  - >-
    Cruise: eq 1 gives 1034.1 W at 12 m/s (43.2 km/h) with the package and 878.4 W without, less
    than the momentum-theory hover power (1508.7 W and 1171.7 W): eq 1 is a lift-to-drag estimate
    that a multirotor, which carries its weight on its rotors at every speed, does not reach.
    cruise_min_hover_fraction 1.0 floors the cruise at the hover power. Descent is flown at the
    hover power (vortex-ring state, as flight_plan.py implements it).
  - >-
    Check against paper 001 (simulated on config/battery_paper001_uav.yaml from SOC 0.95 as in
    the paper, 0.1 s steps, power solved for current at every step; tests/unit/test_flight_plan.py
    repeats it): mean power 1370 W; mean current 69.7 A against the paper's 86.61 A (-19.5 %);
    end SOC 36.7 % against 21.59 %. With eq 1 as printed (no floor) it would be 49.1 A. The
    paper's profile (Suwe et al. 2022, its Fig. 4) is not tabulated; it includes accelerations
    and parasitic drag at 12 m/s that eq 1 and momentum theory leave out. An effective eta of
    0.43 instead of 0.5 (every leg x 1.15, mean power 1571 W) reproduces the paper's mean
    current and then ends at SOC 22.6 % (paper 21.59 %): the paper's profile and pack agree with
    each other, and this plan is 15 % light. The plan's uncertainty (+/-30 %) covers the gap.
  - >-
    After the mission (on the ground in the paper) the last leg's load, the hover power without
    package, is kept until EOD: the EOD is the one "had it kept flying" (as paper 002 defines it).
vehicle:
  mass_kg: 10.0                  # paper 001 section 2.1
  rotor_count: 6                 # hexacopter
  rotor_diameter_m: 0.5334       # 21 in, Matrice 600 Pro (assumption, see above)
  efficiency: 0.5                # paper 000
  lift_to_drag: 3.0              # paper 000
  electronics_w: 100.0           # paper 000
  cruise_min_hover_fraction: 1.0
uncertainty: 0.3                 # paper 002
after_last_leg: repeat
legs:
  - {name: climb_a, height_m: 120.0,
     energy_model: {mode: climb, climb_rate_mps: 3.61, payload_kg: 2.0}}
  - {name: hover_a, duration_s: 10.0, energy_model: {mode: hover, payload_kg: 2.0}}
  - {name: cruise_ab, distance_km: 5.0,
     energy_model: {mode: cruise, speed_mps: 12.0, payload_kg: 2.0}}
  - {name: hover_b, duration_s: 10.0, energy_model: {mode: hover, payload_kg: 2.0}}
  - {name: descend_b, height_m: 120.0,
     energy_model: {mode: descend, descent_rate_mps: 3.61, payload_kg: 2.0}}
  - {name: climb_b, height_m: 120.0, energy_model: {mode: climb, climb_rate_mps: 3.61}}
  - {name: hover_b2, duration_s: 10.0, energy_model: {mode: hover}}
  - {name: cruise_ba, distance_km: 5.0, energy_model: {mode: cruise, speed_mps: 12.0}}
  - {name: hover_a2, duration_s: 10.0, energy_model: {mode: hover}}
  - {name: descend_a, height_m: 120.0, energy_model: {mode: descend, descent_rate_mps: 3.61}}
