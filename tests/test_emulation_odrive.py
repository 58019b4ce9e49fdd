"""Acceptance: the simulated ODrive driven by a DBC client (cantools on an ODrive-format DBC
written from ODrive's CAN Simple documentation, tests/data), and the 0.6.x details: every
axis state decoded, the 8-byte Set_Axis_State, the watchdog fed by every command and checked
in every state, the Vel_FF scale from the config, the observed heartbeat period checked."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from drivers.config import BusConfig, DriveConfig
from drivers.drives.odrive.codec import (
    AxisError,
    AxisState,
    OdriveHeartbeat,
    decode_heartbeat,
    decode_set_input_pos,
    encode_heartbeat,
)
from drivers.drives.odrive.drive import OdriveDrive, odrive_settings
from drivers.wirearm_codec import DriveState
from sim.config import load_sim_config
from sim.devices import SimDrive
from sim.odrive_node import OdriveNode
from tests.emulation_support import DeviceServer

ROOT = Path(__file__).resolve().parent.parent


def _load_dbc() -> cantools.database.can.Database:
    database = cantools.database.load_file(str(ROOT / "tests" / "data" /
                                               "odrive_cansimple_node3.dbc"))
    assert isinstance(database, cantools.database.can.Database)
    return database


DBC = _load_dbc()
WATCHDOG_BIT = int(AxisError.WATCHDOG_TIMER_EXPIRED)


class DbcClient:
    """Sends and reads ODrive frames by DBC message name only."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.latest: dict[str, dict[str, Any]] = {}

    def send(self, name: str, **signals: float) -> None:
        message = DBC.get_message_by_name(name)
        self.bus.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                                  data=message.encode(signals) if signals else b""))

    def pump(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            message = DBC.get_message_by_frame_id(msg.arbitration_id)
            decoded = message.decode(bytes(msg.data), decode_choices=False)
            assert isinstance(decoded, dict)
            self.latest[message.name] = decoded

    def wait(self, name: str, condition: Callable[[dict[str, Any]], bool],
             feed: Callable[[], None] | None = None, timeout_s: float = 5.0) -> dict[str, Any]:
        """The first decoded `name` that meets `condition` (calling `feed` every 10 ms)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if feed is not None:
                feed()
            time.sleep(0.01)
            self.pump()
            if name in self.latest and condition(self.latest[name]):
                return self.latest[name]
        raise AssertionError(f"no {name} with the expected content: {self.latest.get(name)}")


@pytest.fixture
def client() -> Iterator[tuple[DbcClient, OdriveNode]]:
    motor = SimDrive(load_sim_config(ROOT / "configs" / "sim.yaml").drives, 0x7F0)
    node = OdriveNode(motor, 3, gear_ratio=1.0, heartbeat_period_s=0.01,
                      watchdog_timeout_s=0.5)  # setpoints every 10 ms: ample on a busy machine
    with DeviceServer(node, motor, status_period_s=0.005) as server:
        yield DbcClient(server.client_bus), node


def test_a_dbc_client_runs_the_axis_and_sees_watchdog_clear_errors_and_estop(
        client: tuple[DbcClient, OdriveNode]) -> None:
    dbc, _ = client
    dbc.wait("Heartbeat", lambda h: h["Axis_State"] == AxisState.IDLE)
    # nothing fed the watchdog: it runs out in IDLE as well
    dbc.wait("Heartbeat", lambda h: h["Axis_Error"] & WATCHDOG_BIT)
    dbc.send("Clear_Errors", Identify=0)
    dbc.wait("Heartbeat", lambda h: h["Axis_Error"] == 0)
    start = dbc.wait("Get_Encoder_Estimates", lambda e: True)["Pos_Estimate"]
    dbc.send("Set_Controller_Mode", Control_Mode=3, Input_Mode=1)
    dbc.send("Set_Input_Pos", Input_Pos=start, Vel_FF=0.0, Torque_FF=0.0)
    dbc.send("Set_Axis_State", Axis_Requested_State=8)  # the DBC's 8 bytes
    target = start + 0.02  # within the motor's following error limit

    def feed() -> None:
        dbc.send("Set_Input_Pos", Input_Pos=target, Vel_FF=0.0, Torque_FF=0.0)

    dbc.wait("Heartbeat", lambda h: h["Axis_State"] == AxisState.CLOSED_LOOP_CONTROL, feed)
    dbc.wait("Get_Encoder_Estimates", lambda e: abs(e["Pos_Estimate"] - target) < 0.002, feed)
    # the setpoints stop: the watchdog idles the axis
    dbc.wait("Heartbeat", lambda h: h["Axis_State"] == AxisState.IDLE
             and h["Axis_Error"] & WATCHDOG_BIT)
    dbc.send("Clear_Errors", Identify=0)
    dbc.send("Estop")
    dbc.wait("Heartbeat", lambda h: h["Axis_Error"] == AxisError.ESTOP_REQUESTED)


def test_any_command_feeds_the_watchdog_even_one_the_emulation_ignores() -> None:
    motor = SimDrive(load_sim_config(ROOT / "configs" / "sim.yaml").drives, 0x7F0)
    node = OdriveNode(motor, 3, gear_ratio=1.0, heartbeat_period_s=0.01,
                      watchdog_timeout_s=0.05)
    set_input_vel = can.Message(arbitration_id=3 << 5 | 0x0D, data=bytes(8),
                                is_extended_id=False)
    for k in range(1, 41):  # 0.4 s of Set_Input_Vel only, 8 watchdog timeouts
        now_s = k * 0.01
        assert not node.handle(set_input_vel, now_s)  # not emulated, but it feeds
        node.advance(now_s)
    errors = [node.axis_error]
    assert node.rejections["0x0d not emulated"] == 40
    node.advance(0.47)  # then silence beyond the timeout, in IDLE
    errors.append(node.axis_error)
    assert errors == [AxisError.NONE, AxisError.WATCHDOG_TIMER_EXPIRED]
    assert node.axis_state is AxisState.IDLE


@pytest.mark.parametrize(("raw", "state"), [(15, AxisState.HARMONIC_CALIBRATION),
                                            (16, AxisState.HARMONIC_CALIBRATION_COMMUTATION),
                                            (200, AxisState.UNDEFINED)])
def test_calibration_and_unknown_states_decode_and_read_as_starting(
        raw: int, state: AxisState) -> None:
    frame = can.Message(arbitration_id=0x021, is_extended_id=False,
                        data=bytes((0x40, 0, 0, 0, raw, 0, 0, 0)))  # CALIBRATION_ERROR
    heartbeat = decode_heartbeat(frame)
    assert heartbeat.axis_state is state
    drive = OdriveDrive("drive1", odrive_settings(_config(), 0))
    assert drive.handle(frame, 0.0)
    assert drive._drive_state() is DriveState.FAULT  # the axis error is seen
    drive.handle(can.Message(arbitration_id=0x021, is_extended_id=False,
                             data=bytes((0, 0, 0, 0, raw, 0, 0, 0))), 0.01)
    assert drive._drive_state() is DriveState.STARTING


def _config(**drive: object) -> BusConfig:
    return BusConfig(drives=tuple(  # type: ignore[arg-type]
        DriveConfig.of(n, "odrive", **drive) for n in (1, 2)))


def test_vel_ff_scale_is_a_config_key_used_by_driver_and_emulation() -> None:
    config = _config(input_vel_scale=0.01)
    drive = OdriveDrive("drive1", odrive_settings(config, 0))
    drive.handle(encode_heartbeat(1, OdriveHeartbeat(AxisError.NONE, AxisState.CLOSED_LOOP_CONTROL,
                                                     0, True)), 0.0)
    frames = drive.command_frames(0.0, 100.0, True, 0.0)  # 15.9 rev/s
    assert [f.arbitration_id for f in frames] == [0x02C]
    assert int.from_bytes(bytes(frames[0].data)[4:6], "little", signed=True) == 1592
    assert decode_set_input_pos(frames[0], 0.01).velocity_ff_turns_s == pytest.approx(15.92)
    assert drive.vel_ff_saturated == 0  # 327 rev/s fit at 0.01; 32.8 at the default


def test_the_observed_heartbeat_period_is_checked_against_the_timeout() -> None:
    drive = OdriveDrive("drive1", odrive_settings(_config(heartbeat_period_s=0.02), 0))
    idle = encode_heartbeat(1, OdriveHeartbeat(AxisError.NONE, AxisState.IDLE, 0, True))
    for k in range(4):  # a factory-default ODrive: every 100 ms
        drive.handle(idle, 0.1 * k)
    assert drive.heartbeat_check is not None
    assert "every 0.100 s" in drive.heartbeat_check
    assert "heartbeat_timeout_s to at least 0.250 s" in drive.heartbeat_check
    assert "heartbeat_msg_rate_ms to at most 40" in drive.heartbeat_check
    assert "heartbeat lost" not in drive.health(0.35).detail
    assert drive.heartbeat_check in drive.health(0.45).detail
    quick = OdriveDrive("drive1", odrive_settings(_config(), 0))
    for k in range(4):
        quick.handle(idle, 0.02 * k)
    assert quick.heartbeat_check is None
