# The simulated plant (sim/): the arm's "truth" and its devices. SI units.
# Schema, units and allowed ranges: sim/config.py. The truth arm differs from configs/arm.yaml
# the way a real arm differs from its model: chord wire geometry, joint stiffness +3 %,
# wire spacing -3 %, vertebrae 4 % heavier, routing friction on.
seed: 1
step_period_s: 0.001          # plant tick (real-time runner and lock-step grid)
truth_rate_hz: 100            # truth frames on 0x780.. (debug range); 0 = none

arm:
  link_count: 9
  vertebra_length_m: 0.0125
  joint_gap_m: 0.0025
  joint_stop_deg: 14.25
  joint_stops_enabled: true
  vertebra_mass_kg: 0.00294           # model: 0.00283
  tube_outer_diameter_m: 0.0021
  tube_inner_diameter_m: 0.0020
  tube_modulus_pa: 1.5e9
  joint_stiffness_nm_per_rad: 0.1046  # model: E*I/h0 = 0.1016
  wire_spacing_m: 0.01044             # model: 0.01076
  wire_diameter_m: 0.0005
  wire_modulus_pa: 200.0e9
  wire_free_length_m: 0.5
  pulley_radius_m: 0.01
  pretension_n: 2.0
  max_tension_n: 20.0
  gravity_m_per_s2: 9.81
  gravity_direction: [0.0, -1.0]
  base_angle_rad: 0.0
  wire_model: chord                   # the plant's truth must be chord

wires:
  series_compliance_m_per_n: 2.0e-5   # load cell + routing, in series with l/(E A) = 6.4e-6
  initial_slack_m: [0.0015, 0.0012]   # slack at power-up; the pretension phase takes it up
  initial_tension_n: [0.0, 0.0]       # > 0: start taut at this tension instead (slack 0)

friction:
  enabled: true
  coefficient: 0.05                   # capstan mu
  wrap_angle_rad: [1.5708, 1.5708]    # exp(0.05 * pi/2) = 1.08: 8 % between cell and arm
  presliding_m: 5.0e-5                # wire travel to turn friction round (stiction)

drives:
  bandwidth_hz: 40
  damping_ratio: 1.0
  velocity_limit_rad_s: 20.0
  acceleration_limit_rad_s2: 2000.0
  encoder_counts_per_rev: 16384
  watchdog_timeout_s: 0.05
  following_error_limit_rad: 1.0
  startup_s: 0.05
  status_rate_hz: 1000
  max_counter_step: 2
  rejected_flag_hold_s: 0.1

load_cells:
  noise_std_n: 0.01
  offset_n: [0.03, -0.02]
  resolution_n: 0.001
  sample_rate_hz: 1000
  frame_rate_hz: 1000
  full_scale_n: 50.0

scenario:
  tip_loads: []                       # e.g. [{at_s: 2.0, fey_n: -0.2}] (a 20 g weight at 2 s)
  faults: []                          # e.g. ["wire-break@3", "drop-frames@1:fraction=0.3"]
