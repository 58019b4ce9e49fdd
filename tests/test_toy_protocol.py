"""A fourth drive protocol, "toy", added by following docs/architecture.md ("Adding a drive
protocol") and defined only here: its frames, settings, driver, emulation and registry entry.

If the recipe goes stale (a protocol needs an edit somewhere it does not name), these fail:
the bus config would not load `protocol: toy`, the ids would not be routed, the plant would
not emulate it, or the executive would not reach RUN through it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from controller.config import load_arm_config
from controller.config.schema import ConfigError, spec
from controller.control_config import load_control_config
from drivers.config import BusConfig, DriveConfig, FrameIds, IdConfig, load_bus_config
from drivers.drives.base import DriveFault, DriveProtocol, DriveReading, DriveState, MotorDrive
from drivers.drives.registry import make_drives, registered
from drivers.errors import FrameError
from drivers.frame_supervisor import FrameSupervisor, outside
from drivers.health import Health, HealthState, RejectReason
from drivers.supervised import SupervisedDevice
from drivers.wirearm_codec import DriveControl
from firmware_host.core.executive import Executive
from firmware_host.core.state_machine import State
from sim.config import load_sim_config
from sim.devices import SimDrive
from sim.lockstep import LockstepBus
from sim.motor_link import MotorLink
from sim.plant import Plant
from sim.protocols import make_protocol_devices

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

# -- 1. the protocol's frames: pure encode/decode --------------------------------------------------
COMMAND_BASE = 0x3A0  # + node id: position setpoint (int32 urad of the motor) and flags
STATUS_BASE = 0x3C0  # + node id: position (int32 urad), velocity (int16 mrad/s), state, faults
ENABLE, FAULT_RESET = 0x01, 0x02
_COMMAND = struct.Struct("<iB3x")
_STATUS = struct.Struct("<ihBB")


def toy_frame_ids(node_id: int) -> dict[str, int]:
    return {"COMMAND": COMMAND_BASE + node_id, "STATUS": STATUS_BASE + node_id}


def encode_command(node_id: int, motor_rad: float, flags: int) -> can.Message:
    return can.Message(arbitration_id=COMMAND_BASE + node_id, is_extended_id=False,
                       data=_COMMAND.pack(round(motor_rad * 1e6), flags))


def decode_command(msg: can.Message) -> tuple[float, int]:
    if len(msg.data) != _COMMAND.size:
        raise FrameError(RejectReason.WRONG_DLC, f"{len(msg.data)} bytes")
    position_urad, flags = _COMMAND.unpack(bytes(msg.data))
    return position_urad * 1e-6, flags


@dataclass(frozen=True)
class ToyStatus:
    motor_rad: float
    motor_rad_s: float
    state: DriveState
    faults: DriveFault


def encode_status(node_id: int, status: ToyStatus) -> can.Message:
    return can.Message(arbitration_id=STATUS_BASE + node_id, is_extended_id=False,
                       data=_STATUS.pack(round(status.motor_rad * 1e6),
                                         round(status.motor_rad_s * 1e3),
                                         int(status.state), int(status.faults)))


def decode_status(msg: can.Message) -> ToyStatus:
    if len(msg.data) != _STATUS.size:
        raise FrameError(RejectReason.WRONG_DLC, f"{len(msg.data)} bytes")
    position_urad, velocity_mrad_s, state, faults = _STATUS.unpack(bytes(msg.data))
    try:
        return ToyStatus(position_urad * 1e-6, velocity_mrad_s * 1e-3, DriveState(state),
                         DriveFault(faults))
    except ValueError as err:
        raise FrameError(RejectReason.OUT_OF_RANGE, str(err)) from err


# -- 2. its keys in bus.yaml -----------------------------------------------------------------------
@dataclass(frozen=True)
class ToyConfig:
    gear_ratio: float = spec(default=1.0, min=0.001, max=1000.0,
                             doc="motor revolutions per pulley revolution")


def toy_problems(settings: ToyConfig, key: str) -> list[tuple[str, object, str]]:
    if settings.gear_ratio == 13.0:  # something only the protocol knows
        return [(f"{key}.gear_ratio", settings.gear_ratio, "13 is unlucky for toy drives")]
    return []


# -- 3. the driver ---------------------------------------------------------------------------------
class ToyDrive(SupervisedDevice[ToyStatus], MotorDrive):
    def __init__(self, name: str, node_id: int, gear_ratio: float, *, stale_after_s: float,
                 position_limit_rad: float) -> None:
        self.name = name
        self.node_id = node_id
        self.gear_ratio = gear_ratio
        self._limit_rad = position_limit_rad
        self._rx = FrameSupervisor(name, STATUS_BASE + node_id, decode_status, None,
                                   self._implausible, stale_after_s=stale_after_s,
                                   max_counter_step=2, log_interval_s=1.0)
        self._reset = False

    @classmethod
    def from_config(cls, config: BusConfig, index: int) -> ToyDrive:
        drive = config.drives[index]
        return cls(f"drive{index + 1}", drive.node_id, drive.settings.gear_ratio,
                   stale_after_s=config.timing.drive_stale_after_s,
                   position_limit_rad=config.limits.pulley_position_limit_rad)

    def _implausible(self, status: ToyStatus) -> str | None:
        if outside(status.motor_rad / self.gear_ratio, self._limit_rad):
            return f"position {status.motor_rad / self.gear_ratio:g} rad"
        return None

    def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                       now: float) -> list[can.Message]:
        del velocity_rad_s, now
        flags = FAULT_RESET if self._reset else (ENABLE if enable else 0)
        self._reset = False
        return [encode_command(self.node_id, position_rad * self.gear_ratio, flags)]

    def status(self) -> DriveReading | None:
        reading = self.latest_reading()
        if reading is None:
            return None
        latest, received_s = reading
        return DriveReading(latest.motor_rad / self.gear_ratio,
                            latest.motor_rad_s / self.gear_ratio, latest.state, latest.faults,
                            received_s, 0)

    def health_state(self, now: float) -> HealthState:
        if self._rx.freshness(now) is HealthState.STALE or self._rx.latest is None:
            return HealthState.STALE
        latest = self._rx.latest
        if latest.state is DriveState.FAULT or latest.faults:
            return HealthState.FAULTED
        return HealthState.FRESH

    def health(self, now: float) -> Health:
        return self.health_record(self.health_state(now))

    def request_fault_reset(self) -> None:
        self._reset = True


# -- 4. the plant's emulation of its firmware ------------------------------------------------------
class ToyFirmware:
    """A toy drive in front of a plant motor: it does what the last command frame said."""

    def __init__(self, motor: SimDrive, node_id: int, gear_ratio: float) -> None:
        self.link = MotorLink(motor)
        self.node_id = node_id
        self.gear_ratio = gear_ratio
        self.commands = 0

    def receive_ids(self) -> set[int]:
        return {COMMAND_BASE + self.node_id}

    def handle(self, msg: can.Message, now_s: float) -> bool:
        try:
            motor_rad, flags = decode_command(msg)
        except FrameError:
            return False
        self.commands += 1
        if flags & FAULT_RESET:
            self.link.command(DriveControl.FAULT_RESET, now_s)
        elif flags & ENABLE:
            if not self.link.enabled:  # enabling is a transition for the motor
                self.link.command(DriveControl.DISABLE, now_s)
            self.link.command(DriveControl.ENABLE, now_s, motor_rad / self.gear_ratio)
        else:
            self.link.command(DriveControl.DISABLE, now_s)
        return True

    def advance(self, now_s: float) -> None:
        self.link.refresh(now_s)  # the firmware keeps the motor commanded each tick

    def outgoing(self, now_s: float) -> list[can.Message]:
        del now_s
        return []

    def status_frames(self, now_s: float) -> list[can.Message]:
        del now_s
        return [encode_status(self.node_id, ToyStatus(
            self.link.position_rad() * self.gear_ratio,
            self.link.velocity_rad_s() * self.gear_ratio, self.link.motor.state,
            self.link.faults))]


def emulate_toy(motor: SimDrive, drive: DriveConfig, start_s: float) -> ToyFirmware:
    del start_s
    return ToyFirmware(motor, drive.node_id, drive.settings.gear_ratio)


# -- 5. the registry entry -------------------------------------------------------------------------
TOY = DriveProtocol(name="toy", settings=ToyConfig, make_driver=ToyDrive.from_config,
                    frame_ids=toy_frame_ids, to_controller=frozenset({"STATUS"}),
                    validate=toy_problems, emulation=f"{__name__}:emulate_toy")


@pytest.fixture
def toy() -> Iterator[DriveProtocol]:
    with registered(TOY) as entry:
        yield entry


def _bus(tmp_path: Path, drives: str) -> BusConfig:
    path = tmp_path / "bus.yaml"
    path.write_text(f"drives: {drives}\n", encoding="utf-8")
    return load_bus_config(path)


def test_the_toy_frames_have_exact_bytes() -> None:
    assert encode_command(3, -0.5, ENABLE).data == bytes.fromhex("e05ef8ff" "01000000")
    assert encode_command(3, -0.5, ENABLE).arbitration_id == 0x3A3
    status = encode_status(1, ToyStatus(1.25, -2.0, DriveState.ENABLED, DriveFault.NONE))
    assert status.arbitration_id == 0x3C1
    assert status.data == bytes.fromhex("d0121300" "30f8" "01" "00")
    assert decode_status(status) == ToyStatus(1.25, -2.0, DriveState.ENABLED, DriveFault.NONE)
    with pytest.raises(FrameError):
        decode_status(can.Message(arbitration_id=0x3C1, data=b"\x00" * 7))


def test_bus_yaml_loads_the_toy_section_and_names_a_bad_key(toy, tmp_path) -> None:
    config = _bus(tmp_path, "[{node_id: 1, protocol: toy, toy: {gear_ratio: 4.0}},"
                            " {node_id: 2, protocol: toy, gear_ratio: 2.0}]")
    assert [d.settings for d in config.drives] == [ToyConfig(4.0), ToyConfig(2.0)]
    with pytest.raises(ConfigError) as info:
        _bus(tmp_path, "[{node_id: 1, protocol: toy, toy: {counts_per_rev: 4096}},"
                       " {node_id: 2}]")
    assert (info.value.key, info.value.value) == ("drives[0].toy.counts_per_rev", 4096)
    assert "a key of cia402, not of protocol 'toy'" in info.value.allowed
    with pytest.raises(ConfigError) as info:
        _bus(tmp_path, "[{node_id: 1, protocol: toy, gear_ratoi: 2}, {node_id: 2}]")
    assert info.value.key == "drives[0].gear_ratoi"
    with pytest.raises(ConfigError) as info:  # the entry's own validation runs on load
        _bus(tmp_path, "[{node_id: 1, protocol: toy, gear_ratio: 13}, {node_id: 2}]")
    assert info.value.key == "drives[0].gear_ratio"


def test_an_unregistered_protocol_is_a_config_error(tmp_path) -> None:
    with pytest.raises(ConfigError) as info:
        _bus(tmp_path, "[{node_id: 1, protocol: toy}, {node_id: 2}]")
    assert info.value.key == "drives[0].protocol"
    assert "'wirearm', 'cia402', 'odrive'" in info.value.allowed


def test_the_toy_ids_are_routed_and_clash_checked(toy) -> None:
    config = BusConfig(drives=(DriveConfig.of(1, "toy"), DriveConfig.of(2, "toy")))
    ids = FrameIds(config)
    assert {0x3C1, 0x3C2} <= set(ids.controller_receive_ids())
    assert {0x3A1, 0x3A2} <= set(ids.plant_receive_ids())
    assert [type(d) for d in make_drives(config)] == [ToyDrive, ToyDrive]
    clash = BusConfig(ids=IdConfig(jog_id=0x3A2),
                      drives=(DriveConfig.of(1, "toy"), DriveConfig.of(2, "toy")))
    assert any(key == "drives[1].node_id" and "0x3a2 is already used by Jog" in why
               for key, _, why in clash.validate())


def test_the_plant_emulates_the_toy_firmware(toy) -> None:
    config = BusConfig(drives=(DriveConfig.of(1, "toy", gear_ratio=3.0), DriveConfig.of(2)))
    sim = load_sim_config(CONFIGS / "sim.yaml")
    motors = [SimDrive(sim.drives, 0x7F0), SimDrive(sim.drives, 0x7F1)]
    devices = make_protocol_devices(config, motors)
    assert isinstance(devices[0], ToyFirmware) and devices[0].gear_ratio == 3.0
    assert devices[1] is None  # the wirearm drive: the plant's SimDrive speaks it


@pytest.mark.slow  # two seconds of lock-step plant
def test_the_executive_reaches_run_through_toy_drives(toy) -> None:
    bus_config = BusConfig(drives=(DriveConfig.of(1, "toy", gear_ratio=2.0),
                                   DriveConfig.of(2, "toy", gear_ratio=2.0)))
    assert bus_config.validate() == []
    plant = Plant(load_sim_config(CONFIGS / "sim.yaml"), bus_config)
    control = load_control_config(CONFIGS / "control.yaml")
    states: list[State] = []
    with LockstepBus(plant) as sim:
        executive = Executive(sim.controller_bus, load_arm_config(CONFIGS / "arm.yaml"),
                              control, bus_config)
        executive.startup(0.0)
        for k in range(1, round(2.2 / control.period_s) + 1):
            now = k * control.period_s
            sim.advance_to(now)
            report = executive.cycle(now, control.period_s)
            if not states or states[-1] is not report.state:
                states.append(report.state)
    firmware: Sequence[ToyFirmware] = [d for d in plant.protocol_devices
                                       if isinstance(d, ToyFirmware)]
    assert [type(d) for d in executive.drives] == [ToyDrive, ToyDrive]
    assert states == [State.WAIT_DEVICES, State.PRETENSION, State.RUN]
    assert all(f.commands > 1000 for f in firmware)  # every cycle's setpoint went through
    # The motors moved where the toy setpoints (pulley angle x gear ratio / gear ratio) said.
    drive1 = executive.drives[0].status()
    assert drive1 is not None and drive1.state is DriveState.ENABLED
    assert math.isclose(drive1.position_rad, plant.drives[0].position_rad, abs_tol=2e-3)
