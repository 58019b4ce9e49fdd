"""The CiA 402 drive protocol (CANopen: NMT, SDO start-up, SYNC + PDOs): its registry entry.

`codec` (pure frames and units), `states` (the power-state table), `startup` (NMT + SDO
configuration), `drive` (`Cia402Drive`), `config` (its keys in bus.yaml).
"""

from drivers.drives.base import DriveProtocol
from drivers.drives.cia402.codec import cia402_frame_ids
from drivers.drives.cia402.config import Cia402Config, cia402_problems
from drivers.drives.cia402.drive import Cia402Drive

PROTOCOL = DriveProtocol(
    name="cia402", settings=Cia402Config, make_driver=Cia402Drive.from_config,
    frame_ids=cia402_frame_ids,
    to_controller=frozenset({"EMCY", "TPDO1", "TPDO2", "SDO response", "Heartbeat"}),
    validate=cia402_problems, emulation="sim.cia402_slave:emulate_cia402",
    # 0x6077 counts per mille of the rated torque (0x6076), at the motor
    torque_quantum_nm=lambda settings: settings.rated_torque_nm * 1e-3 * settings.gear_ratio)
