# The control loop (controller/control_config.py has every key's unit, range and meaning).
loop_rate_hz: 500              # 39 % of a 1 Mbit/s bus worst case (docs/bus.md); 1 kHz is 78 %
tension_bandwidth_hz: 3.0      # PI bandwidth; gains come from the model's wire+arm compliance
proportional_ratio: 0.0        # integral action only: robust to the drive lag and wire stiction
tension_filter_hz: 30.0
tip_feedback_enabled: true     # outer loop on the tip angle estimated from the wire lengths
tip_feedback_bandwidth_hz: 0.5 # (the original slow tip loop: used only with the load observer off)
tip_correction_limit_rad: 0.8
feedforward_enabled: true
feedback_enabled: true
# Model corrections from the rig's own sensors (docs/controller.md); all off = the original law.
friction_compensation_enabled: true   # cell setpoint T_arm / r, r the capstan ratio by travel
routing_friction_coefficient: 0.04    # mu (datasheet); conservative: the observer takes the rest
routing_wrap_angle_rad: 1.5708        # phi
routing_presliding_m: 5.0e-5          # travel over which the friction turns round
friction_identification_enabled: true  # mu from the observer's residual at reversals
load_event_hold_enabled: true  # tension integrator holds while a load step is unabsorbed
load_event_common_bandwidth_hz: 3.0  # ... its differential part only: the common mode acts
load_observer_enabled: true           # unknown tip force from the wire-kinematic tip angle
load_cell_noise_n: 0.01               # datasheet, 1 sigma: bounds the observer's bandwidth
tip_noise_allowance_rad: 0.002        # tip noise the observer may add
presliding_gain_enabled: true         # PI on C with the presliding spring in series
tension_gain_schedule_enabled: true   # PI on C at the current solution, free joints
series_compliance_estimate_enabled: true  # load cell + routing compliance, online (wire_stretch)
series_compliance_max_m_per_n: 4.0e-5     # its bound: loop gain at most x4.1 on a rigid wire
slack_take_up_rad_s: 2.0              # reel in a wire a sudden load left slack
min_tension_n: 0.5
max_unknown_tip_mass_kg: 0.020       # heaviest weight hung unannounced (controller/slack_margin.py)
pretension_from_tip_load_enabled: false  # true: hold Tp* = 3.55 N so it cannot slacken a wire; costs tip RMS (docs/controller.md)
max_tension_n: 15.0
over_tension_fault_n: 18.0
pulley_travel_rad: 3.0
pulley_velocity_limit_rad_s: 6.0
max_correction_rad: 0.5
pretension_ramp_n_per_s: 4.0
pretension_take_up_rad_s: 0.3
pretension_tolerance_n: 0.1
pretension_settle_s: 0.2
pretension_timeout_s: 10.0
device_wait_timeout_s: 5.0
drive_enable_grace_s: 0.3      # from the first enable command to ENABLED (freshness: bus.yaml timing)
overrun_fault_streak: 20
jog_max_rate_rad_s: 0.5
jog_max_accel_rad_s2: 8.0      # from the 0.5 rad/s limit to rest in 62 ms (< 100 ms)
target_min_rad: -1.9
target_max_rad: 1.9
known_tip_fex_n: 0.0
known_tip_fey_n: 0.0
known_tip_me_nm: 0.0
zero_pose_tip_angle_rad: null  # the rig's tip angle at the pulley zero, measured once; null: model
zero_pose_anchor_enabled: true  # the wires since both got taut check the zero (a weight hung meanwhile)
zero_pose_weight_threshold_n: 0.05  # ... and a tip force above this is a weight hung meanwhile
safe_action: pretension        # hold | pretension (only after faults that leave the devices healthy)
safe_slew_rad_s: 1.0
following_error_limit_rad: 0.1   # normal tracking stays below 0.05 rad
tension_error_fault_n: 3.0       # normal tracking stays below ~1.2 N (the weight's hanging transient)
heartbeat_rate_hz: 10.0
auto_run: true
