"""The ODrive drive protocol (CAN Simple): its registry entry.

`codec` (pure frames and units), `drive` (`OdriveDrive`), `config` (its keys in bus.yaml).
"""

from drivers.drives.base import DriveProtocol
from drivers.drives.odrive.codec import CMD_MASK, odrive_frame_ids, odrive_id_block
from drivers.drives.odrive.config import OdriveConfig, odrive_problems
from drivers.drives.odrive.drive import OdriveDrive


def odrive_claimed_ids(node_id: int) -> dict[str, int]:
    """Every id of the axis's block, by name: all of them are commands to it."""
    names = {frame_id: name for name, frame_id in odrive_frame_ids(node_id).items()}
    return {names.get(frame_id, f"cmd 0x{frame_id & CMD_MASK:02x}"): frame_id
            for frame_id in odrive_id_block(node_id)}


# ODrive ids are node << 5 | cmd: nodes 1 and 2 would overlap our 0x040..0x05F frames.
PROTOCOL = DriveProtocol(
    name="odrive", settings=OdriveConfig, make_driver=OdriveDrive.from_config,
    frame_ids=odrive_frame_ids,
    to_controller=frozenset({"HEARTBEAT", "GET_ENCODER_ESTIMATES", "GET_IQ"}),
    id_block=odrive_claimed_ids, validate=odrive_problems,
    emulation="sim.odrive_node:emulate_odrive", default_node_ids=(10, 11),
    torque_quantum_nm=lambda settings: 0.0)  # Iq is a float
