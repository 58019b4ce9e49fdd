# The paper's arm (Li, Du, Yu, Ren), conventions of shared/model-notes.md. SI units.
link_count: 9                 # moving links ("ten vertebrae including the base")
vertebra_length_m: 0.0125     # H
joint_gap_m: 0.0025           # h0
joint_stop_deg: 14.25         # tan(stop/2) = h0 / (2 * 10 mm face radius)
joint_stops_enabled: true
vertebra_mass_kg: 0.00283
tube_outer_diameter_m: 0.0021
tube_inner_diameter_m: 0.0020
tube_modulus_pa: 1.5e9        # k = E*I/h0 ~ 0.1016 N*m/rad
joint_stiffness_nm_per_rad: null
wire_spacing_m: 0.01076       # d, fitted to the paper's Exp. 1 (see model notes)
wire_diameter_m: 0.0005       # steel
wire_modulus_pa: 200.0e9
wire_free_length_m: 0.5       # pulley to tip
pulley_radius_m: 0.01
pretension_n: 2.0
max_tension_n: 20.0
gravity_m_per_s2: 9.81
gravity_direction: [0.0, -1.0]  # arm horizontal, +y up
base_angle_rad: 0.0
wire_model: ideal             # ideal | chord
