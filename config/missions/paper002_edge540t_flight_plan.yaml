# Flight plan: paper 002's sample flight of NASA's Edge-540T electric aircraft as the EOD
# predictor knows it (section 4.3: phases 1-4 of the flight plan, "the battery load predicted for
# phase 4 of the flight plan is assumed to continue until the battery system EOD condition is
# observed"). Loads are the power of ONE of the four powertrain batteries (one 5-cell pack,
# config/battery_paper002_edge540t.yaml), at its terminals. The flight as flown, with the
# landing and taxi, is paper002_edge540t_experiment.yaml.
name: paper002_edge540t_flight_plan
source: >
  Paper 002 section 4.3 (phases and durations: takeoff and climb 60 s; 75 % throttle 275 s;
  85 % throttle 228 s; 75 % throttle 142 s; ground truth: knee at about 1410 s, EOD had it kept
  flying 1410 - 193 = 1217 s), section 3.3 (the ESC drives the motors at a duty cycle set by
  the throttle; the runway discharge matched the RPM of the 75 % phase; the current rises as the
  voltage falls "to meet the power demand dictated by the throttle set-point": the load is a
  power), section 4.3 (load constant over each leg, +/-30 % uniform uncertainty).
assumptions:
  - >-
    Throttle to power: the ESC's duty cycle sets the motor voltage, the propeller RPM follows it,
    and a propeller absorbs power as RPM^3 (propeller law), so P(throttle) = P75 (throttle /
    0.75)^3: 85 % draws 1.456 P75. Take-off and climb are taken at full throttle (2.370 P75);
    paper 002 gives no throttle for it (take-offs "peak about 140 A", a peak, not the leg mean).
  - >-
    P75 is not printed (Fig. 12's power plot is not in the text): 327.6 W per battery is the
    value that makes the nominal EOD of this plan 1217 s, the paper's ground truth, on the
    Table 1 model from full charge to the 17 V cut-off (1 s steps, power re-solved for current
    every step). That gives 776.6 W (41.5 A mean) for take-off, 327.6 W (17.4 A at 18.4-19.1 V)
    at 75 %, 476.9 W (26.6 A) at 85 %, 18.4-19.3 A in the last 75 % phase; mean 21.0 A, 7.1 Ah
    of the 7.9 Ah Cmax to EOD (SOC 0.10). Four such batteries give 1.3 kW at 75 % throttle.
    The independent check is the experiment file: with the 193 s landing and taxi inserted, the
    same model reaches 17 V at 1403 s, against the paper's knee at about 1410 s.
  - >-
    Durations from section 4.3's list; section 3.3 puts the landing at 692 s, 13 s earlier than
    the list's 705 s (60 + 275 + 228 + 142): the list is used.
uncertainty: 0.3                # paper 002: U(0.7, 1.3) on every leg's mean load
after_last_leg: repeat          # phase 4's load until EOD (paper 002)
legs:
  - {name: takeoff_climb, duration_s: 60.0, power_w: 776.6}    # full throttle, 2.370 x P75
  - {name: throttle_75, duration_s: 275.0, power_w: 327.6}     # P75
  - {name: throttle_85, duration_s: 228.0, power_w: 476.9}     # (0.85/0.75)^3 x P75
  - {name: throttle_75_b, duration_s: 142.0, power_w: 327.6}   # phase 4, repeated until EOD
