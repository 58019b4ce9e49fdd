# The control loop (controller/control_config.py has every key's unit, range and meaning).
loop_rate_hz: 500              # 39 % of a 1 Mbit/s bus worst case (docs/bus.md); 1 kHz is 78 %
tension_bandwidth_hz: 3.0      # PI bandwidth; gains come from the model's wire+arm compliance
proportional_ratio: 0.0        # integral action only: robust to the drive lag and wire stiction
tension_filter_hz: 30.0
tip_feedback_enabled: true     # outer loop on the tip angle estimated from the wire lengths
tip_feedback_bandwidth_hz: 0.5
tip_correction_limit_rad: 0.8   # an unknown 10 g tip weight needs ~0.6 rad
feedforward_enabled: true
feedback_enabled: true
min_tension_n: 0.5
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
safe_action: pretension        # hold | pretension (only after faults that leave the devices healthy)
safe_slew_rad_s: 1.0
following_error_limit_rad: 0.1   # normal tracking stays below 0.05 rad
tension_error_fault_n: 3.0       # normal tracking stays below ~1.2 N (the weight's hanging transient)
heartbeat_rate_hz: 10.0
auto_run: true
