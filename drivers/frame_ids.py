"""The concrete 11-bit IDs a bus configuration gives every frame (`FrameIds`).

Apart from `drivers.config` so the schema and the ids each have a module; `drivers.config`
re-exports it, where every caller has always imported it from.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drivers.drives.registry import drive_protocol

if TYPE_CHECKING:
    from drivers.config import BusConfig


class FrameIds:
    """The concrete 11-bit IDs of a configuration (index 0 and 1 are drive/cell 1 and 2)."""

    def __init__(self, config: BusConfig) -> None:
        ids = config.ids
        self.estop = ids.estop_id
        self.jog = ids.jog_id
        self.target = ids.target_id
        self.command = ids.command_id
        self.heartbeat = ids.heartbeat_id
        self.truth_tip_angle = ids.truth_base
        self.truth_tip_position = ids.truth_base + 1
        self.drive_command = tuple(ids.drive_command_base + d.node_id for d in config.drives)
        self.drive_status = tuple(ids.drive_status_base + d.node_id for d in config.drives)
        self.tension = tuple(ids.tension_base + n for n in config.load_cell_node_ids)
        # Frames of cia402/odrive drives that we receive, and that their drives receive.
        protocol = [(d.protocol_frame_ids(), drive_protocol(d.protocol).to_controller)
                    for d in config.drives]
        self.protocol_to_controller = tuple(sorted({
            f for p, to_controller in protocol for name, f in p.items()
            if name in to_controller}))
        self.protocol_to_drives = tuple(sorted({
            f for p, to_controller in protocol for name, f in p.items()
            if name not in to_controller}))
        # The operator frames' tags (drivers.operator_auth), when they are on
        self.auth = (config.auth.auth_id,) if config.auth.enabled else ()
        # Each wirearm drive's DriveAuth frame (the tag of its DriveCommand), when auth is on;
        # None for a drive that speaks another protocol (its firmware verifies no tag).
        self.drive_auth: tuple[int | None, ...] = tuple(
            config.auth.drive_auth_base + d.node_id
            if config.auth.enabled and drive_protocol(d.protocol).wirearm_frames else None
            for d in config.drives)

    def named_ids(self) -> dict[str, int]:
        """Every frame name (as in the DBC) and its ID, in priority order."""
        named = {"EStop": self.estop}
        named.update({f"DriveCommand{i + 1}": f for i, f in enumerate(self.drive_command)})
        named.update({"Jog": self.jog, "Target": self.target, "ControllerCommand": self.command})
        named.update({f"Tension{i + 1}": f for i, f in enumerate(self.tension)})
        named.update({f"DriveStatus{i + 1}": f for i, f in enumerate(self.drive_status)})
        named.update({"Heartbeat": self.heartbeat, "TruthTipAngle": self.truth_tip_angle,
                      "TruthTipPosition": self.truth_tip_position})
        return dict(sorted(named.items(), key=lambda item: item[1]))

    def drive_auth_named(self) -> dict[str, int]:
        """The DriveAuth frames in use (auth on, wirearm drives), by name as in the DBC."""
        return {f"DriveAuth{i + 1}": f for i, f in enumerate(self.drive_auth) if f is not None}

    def controller_receive_ids(self) -> tuple[int, ...]:
        """What the controller listens to (its kernel filter on socketcan)."""
        return (self.estop, self.jog, self.target, self.command, *self.auth, *self.tension,
                *self.drive_status, *self.protocol_to_controller)

    def plant_receive_ids(self) -> tuple[int, ...]:
        """What a simulated plant (drives + load cells) listens to."""
        return (self.estop, *self.drive_command, *self.drive_auth_named().values(),
                self.heartbeat, *self.protocol_to_drives)
