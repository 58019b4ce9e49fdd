"""Bus configuration (`configs/bus.yaml`): interface, frame IDs, node IDs, freshness and limits.

Loaded by the one config loader (`controller.config.schema.load_yaml`). `FrameIds` turns the
bases and node IDs into the concrete 11-bit IDs every other module uses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controller.config.paths import shipped_root
from controller.config.schema import load_yaml, spec
from drivers.cia402_codec import VELOCITY_UNITS, cia402_frame_ids, interpolation_time_period
from drivers.odrive_codec import CMD_MASK, odrive_frame_ids, odrive_id_block

DRIVE_PROTOCOLS = ("wirearm", "cia402", "odrive")
CONFIG_ROOT = shipped_root()  # relative paths in the configs resolve against it
MAX_STD_ID = 0x7FF


@dataclass(frozen=True)
class InterfaceConfig:
    interface: str = spec(default="virtual", doc="python-can interface: virtual, socketcan, ...")
    channel: str = spec(default="wirearm",
                        doc="can0/vcan0 on socketcan, any name on virtual")
    bitrate: int = spec(default=1_000_000, unit="bit/s", min=10_000, max=1_000_000,
                        doc="nominal bitrate (ignored by virtual and socketcan: set by ip link)")
    send_timeout_s: float = spec(default=0.0, unit="s", min=0.0, max=0.01,
                                 doc="how long send may wait for TX queue space; 0 = never block")
    receive_own_messages: bool = spec(default=False, doc="see our own frames (monitoring only)")


@dataclass(frozen=True)
class IdConfig:
    estop_id: int = spec(default=0x010, min=0, max=MAX_STD_ID, doc="e-stop, highest priority")
    drive_command_base: int = spec(default=0x020, min=0, max=MAX_STD_ID,
                                   doc="drive command id = base + drive node id")
    jog_id: int = spec(default=0x030, min=0, max=MAX_STD_ID, doc="jog (tip-angle rate)")
    target_id: int = spec(default=0x031, min=0, max=MAX_STD_ID, doc="absolute tip-angle target")
    command_id: int = spec(default=0x032, min=0, max=MAX_STD_ID,
                           doc="controller command (reset, run, stop)")
    tension_base: int = spec(default=0x040, min=0, max=MAX_STD_ID,
                             doc="tension id = base + load-cell node id")
    drive_status_base: int = spec(default=0x050, min=0, max=MAX_STD_ID,
                                  doc="drive status id = base + drive node id")
    heartbeat_id: int = spec(default=0x070, min=0, max=MAX_STD_ID, doc="controller heartbeat")
    truth_base: int = spec(default=0x780, min=0, max=MAX_STD_ID - 15,
                           doc="debug/truth range base..base+15 (simulated plant only)")


@dataclass(frozen=True)
class DriveConfig:
    node_id: int = spec(min=1, max=15, doc="drive node id (low nibble of its frame ids)")
    protocol: str = spec(default="wirearm", choices=DRIVE_PROTOCOLS, doc="drive back-end")
    # Back-end settings (cia402, odrive); the wirearm protocol ignores them.
    gear_ratio: float = spec(default=1.0, min=0.001, max=1000.0,
                             doc="motor revolutions per pulley revolution (cia402, odrive)")
    counts_per_rev: int = spec(default=16384, min=4, max=1 << 24,
                               doc="drive increments per motor revolution (cia402)")
    velocity_unit: str = spec(
        default="inc/s", choices=tuple(VELOCITY_UNITS),
        doc="unit of the drive's velocities, 0x606C (TPDO2) and 0x6081 (profile velocity): "
            "inc/s (CiA 402's increments per second), or motor rpm, 0.1rpm, 0.01rpm, 0.001rpm "
            "(as the drive's own setting, e.g. an EPOS4's 0x60A9, says) (cia402)")
    eds: str = spec(default="configs/cia402_servo.eds",
                    doc="the drive's EDS file, relative to the directory holding configs/ "
                        "(the repository, or an install's share/wirearm) (cia402)")
    cycle_period_s: float = spec(default=0.002, unit="s", min=0.0001, max=0.1,
                                 doc="the control loop period: SYNC period 0x1006 and, in CSP, "
                                     "interpolation time period 0x60C2 (cia402)")
    heartbeat_period_s: float = spec(
        default=0.02, unit="s", min=0.001, max=10.0,
        doc="the drive's heartbeat period (cia402: written to 0x1017; odrive: "
            "axis.config.can.heartbeat_msg_rate_ms, set over USB)")
    heartbeat_timeout_s: float = spec(
        default=0.1, unit="s", min=0.002, max=30.0,
        doc="no heartbeat this long: drive FAULTED (cia402, odrive); > heartbeat_period_s")
    watchdog_timeout_s: float = spec(
        default=0.05, unit="s", min=0.0, max=10.0,
        doc="drive-side setpoint watchdog (cia402: RPDO deadline 0x1400:05, 0 = off; "
            "odrive: axis.config.watchdog_timeout, set over USB)")
    input_vel_scale: float = spec(
        default=0.001, unit="rev/s", min=1e-6, max=1.0,
        doc="odrive: Vel_FF of Set_Input_Pos per count, axis.config.can.input_vel_scale "
            "(0.6.x; 0.001 by default, set over USB)")
    input_torque_scale: float = spec(
        default=0.001, unit="Nm", min=1e-6, max=1.0,
        doc="odrive: Torque_FF of Set_Input_Pos per count, axis.config.can.input_torque_scale "
            "(0.6.x; 0.001 by default)")
    sdo_timeout_s: float = spec(
        default=0.3, unit="s", min=0.01, max=30.0,
        doc="cia402: how long start-up waits for each SDO answer (canopen retries once)")
    rated_torque_nm: float = spec(
        default=0.5, unit="N*m", min=1e-4, max=1000.0,
        doc="cia402: the motor's rated torque (0x6076, its motor data): 0x6077, the torque "
            "actual value in TPDO2, is in per mille of it")
    torque_constant_nm_per_a: float = spec(
        default=0.04, unit="N*m/A", min=1e-5, max=100.0,
        doc="odrive: the motor's torque constant (motor.config.torque_constant), which turns "
            "Iq (Get_Iq) into torque")
    torque_tolerance: float = spec(
        default=0.1, min=0.0, max=1.0,
        doc="relative uncertainty of the drive's torque reading (rated torque or torque "
            "constant, gear efficiency): the torque cross-check's bound grows with it "
            "(cia402, odrive)")
    friction_torque_nm: float = spec(
        default=0.006, unit="N*m", min=0.0, max=100.0,
        doc="the largest torque the drive spends on its own friction (bearings, gearbox), at "
            "the pulley: in its torque reading, not in the wire (cia402, odrive)")

    def eds_path(self) -> Path:
        path = Path(self.eds)
        return path if path.is_absolute() else CONFIG_ROOT / path

    def protocol_frame_ids(self) -> dict[str, int]:
        """The frame ids this drive's own protocol uses (empty for wirearm: in `FrameIds`)."""
        if self.protocol == "cia402":
            return cia402_frame_ids(self.node_id)
        if self.protocol == "odrive":
            return odrive_frame_ids(self.node_id)
        return {}

    def claimed_frame_ids(self) -> dict[str, int]:
        """Every id this drive's protocol reacts to (for the clash check): its frames, and for
        an ODrive its whole block node_id << 5 .. + 31 (all of them are commands to it)."""
        ids = self.protocol_frame_ids()
        if self.protocol != "odrive":
            return ids
        names = {frame_id: name for name, frame_id in ids.items()}
        return {names.get(frame_id, f"cmd 0x{frame_id & CMD_MASK:02x}"): frame_id
                for frame_id in odrive_id_block(self.node_id)}


@dataclass(frozen=True)
class TimingConfig:
    drive_stale_after_s: float = spec(default=0.02, unit="s", min=0.0, min_exclusive=True,
                                      max=1.0, doc="drive status older than this is stale")
    tension_stale_after_s: float = spec(default=0.02, unit="s", min=0.0, min_exclusive=True,
                                        max=1.0, doc="tension older than this is stale")
    jog_stale_after_s: float = spec(default=0.08, unit="s", min=0.0, min_exclusive=True,
                                    max=1.0, doc="jog older than this means rate 0 (< 100 ms)")
    estop_stale_after_s: float = spec(default=0.1, unit="s", min=0.0, min_exclusive=True,
                                      max=1.0, doc="the pendant's e-stop stream silent this "
                                      "long means stopped (5 ticks at 50 Hz)")
    torque_stale_after_s: float = spec(
        default=0.05, unit="s", min=0.0, min_exclusive=True, max=1.0,
        doc="a drive's torque reading (CiA 402 0x6077, ODrive Get_Iq) older than this is not "
            "cross-checked against the load cell")
    max_counter_step: int = spec(default=2, min=1, max=14,
                                 doc="largest accepted counter advance (2: one lost frame ok)")
    log_interval_s: float = spec(default=1.0, unit="s", min=0.0, max=3600.0,
                                 doc="at most one log line per reason and device per interval")


@dataclass(frozen=True)
class LimitsConfig:
    tension_min_n: float = spec(default=-5.0, unit="N", min=-1e4, max=0.0,
                                doc="below this a tension is implausible (rejected)")
    tension_max_n: float = spec(default=200.0, unit="N", min=0.0, min_exclusive=True, max=1e4,
                                doc="above this a tension is implausible (rejected)")
    pulley_position_limit_rad: float = spec(default=300.0, unit="rad", min=0.0,
                                            min_exclusive=True, max=335.0,
                                            doc="|drive position| beyond this is implausible")
    pulley_velocity_limit_rad_s: float = spec(default=30.0, unit="rad/s", min=0.0,
                                              min_exclusive=True, max=32.0,
                                              doc="|drive velocity| beyond this is implausible")
    jog_rate_limit_rad_s: float = spec(default=2.0, unit="rad/s", min=0.0, min_exclusive=True,
                                       max=3.2, doc="|jog rate| beyond this is rejected")
    target_limit_rad: float = spec(default=3.14159, unit="rad", min=0.0, min_exclusive=True,
                                   max=3.2, doc="|target tip angle| beyond this is rejected")


@dataclass(frozen=True)
class AuthConfig:
    enabled: bool = spec(default=False,
                         doc="authenticated operator frames: jog, target, commands and e-stop "
                             "releases count only with a valid Auth frame (drivers.operator_auth)")
    auth_id: int = spec(default=0x033, min=0, max=MAX_STD_ID,
                        doc="the Auth frame's id (freshness + truncated HMAC, after each frame)")
    key_file: str = spec(default="",
                         doc="the operator node's key (hex, >= 16 bytes), a file only its user "
                             "can read (mode 600); the pendant signs with the same key")
    freshness_window_s: float = spec(
        default=5.0, unit="s", min=0.0, max=3600.0,
        doc="the first tag accepted may be this much older than the controller's start "
            "(the pendant's and the controller's wall clocks must agree that well)")


_DEFAULT_AUTH = AuthConfig()
_DEFAULT_INTERFACE = InterfaceConfig()
_DEFAULT_IDS = IdConfig()
_DEFAULT_TIMING = TimingConfig()
_DEFAULT_LIMITS = LimitsConfig()


@dataclass(frozen=True)
class BusConfig:
    bus: InterfaceConfig = spec(default=_DEFAULT_INTERFACE)  # noqa: RUF009 - frozen, immutable
    ids: IdConfig = spec(default=_DEFAULT_IDS)  # noqa: RUF009 - frozen, immutable
    drives: tuple[DriveConfig, DriveConfig] = spec(
        default=(DriveConfig(node_id=1), DriveConfig(node_id=2)), doc="motor drives 1 and 2")
    load_cell_node_ids: tuple[int, int] = spec(default=(1, 2), min=1, max=15,
                                               doc="load cells on wire 1 and 2")
    pendant_node_id: int = spec(default=15, min=0, max=255,
                                doc="EStop source node of the pendant, whose maintained e-stop "
                                "stream, once heard, must not fall silent (0: none)")
    timing: TimingConfig = spec(default=_DEFAULT_TIMING)  # noqa: RUF009 - frozen, immutable
    limits: LimitsConfig = spec(default=_DEFAULT_LIMITS)  # noqa: RUF009 - frozen, immutable
    auth: AuthConfig = spec(default=_DEFAULT_AUTH)  # noqa: RUF009 - frozen, immutable

    def validate(self) -> list[tuple[str, object, str]]:
        problems: list[tuple[str, object, str]] = []
        ids = FrameIds(self).named_ids()
        seen: dict[int, str] = {}
        for name, frame_id in ids.items():
            if frame_id > MAX_STD_ID:
                problems.append((f"ids ({name})", hex(frame_id), "must be an 11-bit id"))
            elif frame_id in seen:
                problems.append((f"ids ({name})", hex(frame_id),
                                 f"already used by {seen[frame_id]}"))
            seen[frame_id] = name
        truth = range(self.ids.truth_base, self.ids.truth_base + 16)
        for name, frame_id in ids.items():
            if frame_id in truth and not name.startswith("Truth"):
                problems.append(("ids.truth_base", hex(self.ids.truth_base),
                                 f"truth range must not contain {name} (0x{frame_id:03x})"))
        problems.extend(self._drive_problems(ids))
        if self.auth.enabled:
            if self.auth.auth_id in seen:
                problems.append(("auth.auth_id", hex(self.auth.auth_id),
                                 f"already used by {seen[self.auth.auth_id]}"))
            if not self.auth.key_file:
                problems.append(("auth.key_file", "", "needed when auth.enabled"))
        return problems

    def _drive_problems(self, ids: dict[str, int]) -> list[tuple[str, object, str]]:
        """Back-end settings, and the drives' protocol ids against every other id in use."""
        problems: list[tuple[str, object, str]] = []
        # Our own frames, minus the DriveCommand/DriveStatus of drives that do not speak them.
        used = {frame_id: name for name, frame_id in ids.items()
                if not any(name == f"Drive{kind}{i + 1}" for kind in ("Command", "Status")
                           for i, d in enumerate(self.drives) if d.protocol != "wirearm")}
        truth = self.ids.truth_base
        for frame_id in range(truth, truth + 16):  # reserved whole, for the simulated plant
            used.setdefault(frame_id, f"the truth range 0x{truth:03x}-0x{truth + 15:03x}")
        shared = {"NMT", "SYNC"}  # CANopen broadcast objects: one per bus, shared by all nodes
        for index, drive in enumerate(self.drives):
            key = f"drives[{index}]"
            label, scope = f"drive{index + 1} {drive.protocol}", ""
            if drive.protocol == "odrive":
                block = odrive_id_block(drive.node_id)
                span = f"0x{block[0]:03x}-0x{block[-1]:03x}"
                label += f" node {drive.node_id} (ids {span})"
                scope = f" takes every id {span} as a command to itself:"
            clashes = []
            for name, frame_id in drive.claimed_frame_ids().items():
                other = used.get(frame_id)
                if other is not None and not (name in shared and other.endswith(name)):
                    clashes.append(f"{name} 0x{frame_id:03x} is already used by {other}")
                used.setdefault(frame_id, f"{label} {name}")
            if clashes:
                more = f" (and {len(clashes) - 1} more)" if len(clashes) > 1 else ""
                problems.append((f"{key}.node_id", drive.node_id,
                                 f"{drive.protocol}{scope} {clashes[0]}{more}"))
            if drive.protocol == "wirearm":
                continue
            if drive.heartbeat_timeout_s <= drive.heartbeat_period_s:
                problems.append((f"{key}.heartbeat_timeout_s", drive.heartbeat_timeout_s,
                                 f"must exceed heartbeat_period_s ({drive.heartbeat_period_s})"))
            if drive.protocol == "cia402":
                if not drive.eds_path().is_file():
                    problems.append((f"{key}.eds", drive.eds,
                                     f"no such file: {drive.eds_path()}"))
                try:  # CSP's interpolation time period 0x60C2 = the cycle period, exactly
                    interpolation_time_period(round(drive.cycle_period_s * 1e6))
                except ValueError as err:
                    problems.append((f"{key}.cycle_period_s", drive.cycle_period_s,
                                     f"{err}, e.g. 0.002 or 0.0025"))
        return problems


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
        protocol = [d.protocol_frame_ids() for d in config.drives]
        self.protocol_to_controller = tuple(sorted({
            f for p in protocol for name, f in p.items()
            if name in _TO_CONTROLLER}))
        self.protocol_to_drives = tuple(sorted({
            f for p in protocol for name, f in p.items()
            if name not in _TO_CONTROLLER}))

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

    def controller_receive_ids(self) -> tuple[int, ...]:
        """What the controller listens to (its kernel filter on socketcan)."""
        return (self.estop, self.jog, self.target, self.command, *self.tension,
                *self.drive_status, *self.protocol_to_controller)

    def plant_receive_ids(self) -> tuple[int, ...]:
        """What a simulated plant (drives + load cells) listens to."""
        return (self.estop, *self.drive_command, self.heartbeat, *self.protocol_to_drives)


# Protocol frame names (drivers.cia402_codec / odrive_codec) that travel drive -> controller.
_TO_CONTROLLER = frozenset({"EMCY", "TPDO1", "TPDO2", "SDO response", "Heartbeat",
                            "HEARTBEAT", "GET_ENCODER_ESTIMATES"})


def load_bus_config(path: str | Path) -> BusConfig:
    """Read and check `configs/bus.yaml` (raises `ConfigError` naming file, key and value)."""
    return load_yaml(BusConfig, path)
