"""ODrive CAN Simple: exact bytes, and OdriveDrive against the emulated ODrive nodes."""

from __future__ import annotations

import math
import struct

import can
import pytest

from drivers.drives.odrive.codec import (
    AxisError,
    AxisState,
    ControlMode,
    EncoderEstimates,
    InputMode,
    InputPos,
    OdriveHeartbeat,
    decode_encoder_estimates,
    decode_heartbeat,
    decode_set_input_pos,
    describe_axis_error,
    encode_clear_errors,
    encode_encoder_estimates,
    encode_estop,
    encode_heartbeat,
    encode_set_axis_state,
    encode_set_controller_mode,
    encode_set_input_pos,
    rad_from_turns,
    turns_from_rad,
)
from drivers.drives.odrive.drive import OdriveDrive, odrive_settings
from drivers.errors import FrameEncodeError
from drivers.health import HealthState
from drivers.wirearm_codec import DriveFault, DriveState
from sim.odrive_node import OdriveNode
from tests.protocol_helpers import DriveLoop, bus_config

CONFIG = bus_config("odrive", (10, 11), gear_ratio=2.0)


@pytest.mark.parametrize(("frame", "frame_id", "data"), [
    (encode_estop(1), 0x022, ""),
    (encode_set_axis_state(1, AxisState.CLOSED_LOOP_CONTROL), 0x027, "08000000"),
    (encode_set_axis_state(10, AxisState.IDLE), 0x147, "01000000"),
    (encode_set_controller_mode(1, ControlMode.POSITION, InputMode.PASSTHROUGH), 0x02B,
     "03000000 01000000"),
    (encode_set_input_pos(1, InputPos(1.5, 2.0, -0.25)), 0x02C, "0000c03f d007 06ff"),
    (encode_clear_errors(1), 0x038, "00"),
    (encode_heartbeat(1, OdriveHeartbeat(AxisError.WATCHDOG_TIMER_EXPIRED, AxisState.IDLE,
                                         0, True)), 0x021, "00000001 01 00 01 00"),
    (encode_encoder_estimates(1, EncoderEstimates(-2.0, 0.5)), 0x029, "000000c0 0000003f"),
])
def test_frames_are_exact_bytes(frame: can.Message, frame_id: int, data: str) -> None:
    assert frame.arbitration_id == frame_id
    assert bytes(frame.data) == bytes.fromhex(data.replace(" ", ""))


def test_round_trips_units_and_ranges() -> None:
    setpoint = decode_set_input_pos(encode_set_input_pos(3, InputPos(-7.25, -1.234, 0.5)))
    assert (setpoint.position_turns, setpoint.torque_ff_nm) == (-7.25, 0.5)
    assert setpoint.velocity_ff_turns_s == pytest.approx(-1.234)
    beat = decode_heartbeat(encode_heartbeat(3, OdriveHeartbeat(
        AxisError.ESTOP_REQUESTED, AxisState.CLOSED_LOOP_CONTROL, 0, False)))
    assert beat.axis_state is AxisState.CLOSED_LOOP_CONTROL
    assert decode_encoder_estimates(encode_encoder_estimates(3, EncoderEstimates(1.0, -1.0)))
    assert turns_from_rad(math.pi, 2.0) == pytest.approx(1.0)  # half a pulley turn, 2:1
    assert rad_from_turns(1.0, 2.0) == pytest.approx(math.pi)
    with pytest.raises(FrameEncodeError):
        encode_set_input_pos(1, InputPos(0.0, 40.0, 0.0))  # Vel_FF is int16 x 0.001 rev/s
    assert describe_axis_error(0x3000000) == "WATCHDOG_TIMER_EXPIRED|ESTOP_REQUESTED"


@pytest.mark.parametrize(("raw", "state"), [
    (5, "SENSORLESS_CONTROL"), (9, "LOCKIN_SPIN"), (10, "ENCODER_DIR_FIND"), (11, "HOMING"),
    (12, "ENCODER_HALL_POLARITY_CALIBRATION"), (13, "ENCODER_HALL_PHASE_CALIBRATION"),
    (14, "ANTICOGGING_CALIBRATION"),
])
def test_heartbeat_decodes_every_0_6_axis_state(raw: int, state: str) -> None:
    # Axis_Error DC_BUS_OVER_CURRENT (0x400), Axis_State raw, Procedure_Result 1 (BUSY)
    msg = can.Message(arbitration_id=0x141, is_extended_id=False,
                      data=bytes.fromhex("00040000") + bytes((raw, 1, 0, 0)))
    beat = decode_heartbeat(msg)
    assert beat.axis_state.name == state and int(beat.axis_state) == raw
    assert beat.axis_error == AxisError.DC_BUS_OVER_CURRENT


def test_an_axis_error_during_homing_is_a_fault_and_homing_is_not_enabled() -> None:
    drive = OdriveDrive("drive1", odrive_settings(CONFIG, 0))
    assert drive.handle(encode_encoder_estimates(10, EncoderEstimates(0.0, 0.0)), 0.0)
    homing = can.Message(arbitration_id=0x141, is_extended_id=False,
                         data=bytes.fromhex("00000000 0b 01 00 00"))
    assert drive.handle(homing, 0.0)
    status = drive.status()
    assert status is not None and status.state is DriveState.STARTING
    assert drive.health(0.0).state is HealthState.FRESH
    homing_error = can.Message(arbitration_id=0x141, is_extended_id=False,
                               data=bytes.fromhex("00040000 0b 01 00 00"))
    assert drive.handle(homing_error, 0.002)
    assert drive.rejections.counts() == {}
    status = drive.status()
    assert status is not None and status.state is DriveState.FAULT
    assert status.faults == DriveFault.OVERCURRENT
    health = drive.health(0.002)
    assert health.state is HealthState.FAULTED
    assert health.detail == "axis error DC_BUS_OVER_CURRENT"


def test_velocity_feed_forward_saturates_at_vel_ff_range_instead_of_raising() -> None:
    # 40:1 and 6 rad/s at the pulley (control.yaml's limit) is 38.2 motor rev/s: beyond
    # Vel_FF's int16 x 0.001 rev/s; the setpoint goes out with Vel_FF at +-32767 counts.
    drive = OdriveDrive("drive1", odrive_settings(bus_config("odrive", (10, 11),
                                                             gear_ratio=40.0), 0))
    drive.handle(encode_heartbeat(10, OdriveHeartbeat(
        AxisError.NONE, AxisState.CLOSED_LOOP_CONTROL, 0, False)), 0.0)
    position = struct.pack("<f", 0.5 * 40.0 / (2 * math.pi))
    for velocity_rad_s, vel_ff in ((6.0, "ff7f"), (-6.0, "0180"), (5.0, "577c")):
        (frame,) = drive.command_frames(0.5, velocity_rad_s, True, 0.002)
        assert frame.arbitration_id == 0x14C
        assert bytes(frame.data) == position + bytes.fromhex(vel_ff + "0000")
    assert drive.vel_ff_saturated == 2  # 5 rad/s (31.831 rev/s, 0x7c57) fits
    with pytest.raises(FrameEncodeError):
        drive.command_frames(0.5, math.nan, True, 0.004)  # a NaN is a bug, not clipped


def test_enable_goes_closed_loop_and_sends_one_setpoint_per_cycle() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(3)
        first = loop.sent[0]
        # Nothing fed the watchdog during the 60 ms boot, and the firmware checks it in IDLE
        # too: Clear_Errors first, then mode once, the measured position as input_pos, then
        # the closed-loop request
        assert [f.arbitration_id for f in first[:4]] == [0x158, 0x14B, 0x14C, 0x147]
        loop.run(20)
        drive = loop.drives[0]
        assert isinstance(drive, OdriveDrive)
        assert drive.axis_state is AxisState.CLOSED_LOOP_CONTROL
        frames = loop.cycle((1.0, -1.0))
        assert [f.arbitration_id for f in frames] == [0x14C, 0x16C]
        # 1 rad pulley * 2:1 / 2 pi = 0.31831 motor turns
        assert bytes(frames[0].data)[:4] == struct.pack("<f", 1.0 / math.pi)
        loop.run(150, lambda k: (1.0, -1.0))
        status = drive.status()
        assert status is not None and status.state is DriveState.ENABLED
        assert status.position_rad == pytest.approx(1.0, abs=1e-3)
        assert drive.health(loop.now_s).state is HealthState.FRESH


def test_disabled_sends_nothing_cyclic_so_only_setpoints_feed_the_watchdog() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(25)
        loop.run(3, enable=False)  # Set_Axis_State(IDLE), once
        loop.run(20, enable=False)
        assert all(frames == [] for frames in loop.sent[-20:])
        node = loop.plant.protocol_devices[0]
        assert isinstance(node, OdriveNode) and node.axis_state is AxisState.IDLE


def test_a_stopped_loop_trips_the_odrive_watchdog_and_clear_errors_recovers() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(25)
        for _ in range(40):  # 80 ms without setpoints: beyond the 50 ms watchdog
            loop.cycle(send=False)
        loop.run(15)
        drive = loop.drives[0]
        health = drive.health(loop.now_s)
        assert health.state is HealthState.FAULTED
        assert drive.health_state(loop.now_s) is HealthState.FAULTED
        assert health.detail == "axis error WATCHDOG_TIMER_EXPIRED"
        status = drive.status()
        assert status is not None and status.state is DriveState.FAULT
        assert status.faults & DriveFault.COMMAND_TIMEOUT
        loop.run(20)  # enable alone does not re-arm a latched error
        assert drive.health(loop.now_s).state is HealthState.FAULTED
        for d in loop.drives:
            d.request_fault_reset()
        loop.run(40)
        assert drive.health(loop.now_s).state is HealthState.FRESH
        assert drive.status() is not None and drive.status().state is DriveState.ENABLED  # type: ignore[union-attr]


def test_estop_and_motor_faults_latch_axis_errors() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(25)
        estop_drive, faulty = loop.drives
        assert isinstance(estop_drive, OdriveDrive)
        estop_drive.request_estop()
        loop.plant.drives[1].raise_fault(DriveFault.OVERCURRENT)
        loop.run(15)
        assert estop_drive.health(loop.now_s).detail == "axis error ESTOP_REQUESTED"
        assert faulty.health(loop.now_s).detail == "axis error DC_BUS_OVER_CURRENT"


def test_heartbeat_loss_is_a_fault() -> None:
    with DriveLoop(CONFIG) as loop:
        loop.run(25)
        drive = loop.drives[0]
        t = loop.now_s
        assert drive.health(t).state is HealthState.FRESH
        assert drive.health(t + 0.2).state is HealthState.FAULTED
        assert drive.health_state(t) is HealthState.FRESH  # the loop's fast path agrees
        assert drive.health_state(t + 0.2) is HealthState.FAULTED
        assert drive.health_state(t + 1e-4 + 0.5) is drive.health(t + 1e-4 + 0.5).state
        assert "heartbeat lost" in drive.health(t + 0.2).detail
