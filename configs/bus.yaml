# The CAN bus: interface, frame IDs, node IDs, freshness and plausibility (SI units).
# Schema and allowed ranges: drivers/config.py. Frame layouts: drivers/layout.py, docs/bus.md,
# configs/wirearm.dbc (render another DBC for other IDs with drivers.dbc.render_dbc).
bus:
  interface: virtual        # virtual (embedded default), socketcan, or any python-can interface
  channel: wirearm          # can0 / vcan0 on socketcan
  bitrate: 1000000          # bit/s (socketcan: set with `ip link set can0 type can bitrate ...`)
  send_timeout_s: 0.0       # never block the loop on a full TX queue; count it instead
  receive_own_messages: false

# Lower ID = higher priority: e-stop, commands, sensor data, status/heartbeat.
# The block 0x010-0x07F avoids CANopen's predefined IDs (SYNC 0x080, EMCY, PDO, SDO, NMT
# heartbeat) so CiA 402 drives can share the bus later.
ids:
  estop_id: 0x010
  drive_command_base: 0x020   # + drive node id
  jog_id: 0x030
  target_id: 0x031
  command_id: 0x032           # reset / run / stop: between Target and the tensions
  tension_base: 0x040         # + load-cell node id
  drive_status_base: 0x050    # + drive node id
  heartbeat_id: 0x070
  truth_base: 0x780           # 0x780-0x78F: simulated plant's truth (debug only)

drives:
  - {node_id: 1, protocol: wirearm}
  - {node_id: 2, protocol: wirearm}
load_cell_node_ids: [1, 2]

timing:
  drive_stale_after_s: 0.02   # 10 cycles at 500 Hz
  tension_stale_after_s: 0.02
  jog_stale_after_s: 0.08     # the target stops within 100 ms of the last jog frame
  torque_stale_after_s: 0.05  # drive torque (CiA 402 0x6077, ODrive Iq) for the cross-check
  max_counter_step: 2         # one lost frame is tolerated
  log_interval_s: 1.0

limits:
  tension_min_n: -5.0
  tension_max_n: 200.0
  pulley_position_limit_rad: 300.0    # DriveStatus holds +-335 rad
  pulley_velocity_limit_rad_s: 30.0
  jog_rate_limit_rad_s: 2.0
  target_limit_rad: 3.14159

# Authenticated frames (docs/safety.md), off by default: on, the pendant follows every frame
# with an Auth frame (freshness + truncated HMAC) and the controller ignores jog, target,
# commands and e-stop releases without a valid one; the controller follows every DriveCommand
# to a wirearm drive with a DriveAuth frame and the drive ignores commands without one. Each
# node has its own key file; both ends of a pair read the same one.
auth:
  enabled: false
  auth_id: 0x033
  key_file: ""                # hex, >= 16 bytes, chmod 600 (openssl rand -hex 32 > pendant.key)
  freshness_window_s: 5.0     # the two hosts' wall clocks must agree this well
  other_operator_node_ids: [] # more operator nodes than pendant_node_id, each with its key:
  other_operator_key_files: [] #   one file per node, in the same order
  drive_auth_base: 0x028      # + drive node id: DriveAuth1 0x029, DriveAuth2 0x02A
  drive_key_files: ["", ""]   # drive 1's and 2's keys (wirearm drives; cia402/odrive: unused)
