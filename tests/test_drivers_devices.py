"""Drive, load-cell and operator drivers: what is accepted, what is rejected, and why."""

from __future__ import annotations

import dataclasses

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.config import BusConfig, FrameIds
from drivers.drives.base import DriveReading
from drivers.drives.registry import make_drives
from drivers.drives.wirearm import WirearmDrive
from drivers.health import HealthState, RejectionCounter, RejectReason
from drivers.jog import OperatorInput
from drivers.loadcell import LoadCell
from drivers.wirearm_codec import (
    DriveControl,
    DriveFault,
    DriveState,
    DriveStatus,
    EStop,
    Jog,
    Target,
    Tension,
    TensionFlag,
)

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)


def status(counter: int, position: float = 0.5, state: DriveState = DriveState.ENABLED,
           faults: DriveFault = DriveFault.NONE, accepted: int = 0, velocity: float = 0.0,
           frame_id: int = IDS.drive_status[0]) -> can.Message:
    return codec.encode_drive_status(
        frame_id, DriveStatus(position, velocity, state, faults, accepted, counter))


def tension(counter: int, newtons: float = 2.0, flags: TensionFlag = TensionFlag.NONE,
            frame_id: int = IDS.tension[0]) -> can.Message:
    return codec.encode_tension(frame_id, Tension(newtons, flags, counter))


def test_drive_builds_command_frames_with_rolling_counter_and_crc():
    drive = WirearmDrive.from_config(CONFIG, 0)
    frames = [drive.command_frames(0.1 * i, 0.0, True, now=0.0) for i in range(17)]
    decoded = [codec.decode_drive_command(f[0]) for f in frames]  # decode checks the CRC
    assert [d.counter for d in decoded] == [*range(16), 0]
    assert all(f[0].arbitration_id == 0x021 for f in frames)
    assert decoded[3].position_rad == pytest.approx(0.3)
    assert decoded[0].control is DriveControl.ENABLE
    assert codec.decode_drive_command(
        drive.command_frames(0.0, 0.0, False, 0.0)[0]).control is DriveControl.DISABLE


def test_fault_reset_is_sent_once_then_normal_control_resumes():
    drive = WirearmDrive.from_config(CONFIG, 1)
    drive.request_fault_reset()
    first = codec.decode_drive_command(drive.command_frames(0.0, 0.0, True, 0.0)[0])
    second = codec.decode_drive_command(drive.command_frames(0.0, 0.0, True, 0.0)[0])
    assert (first.control, second.control) == (DriveControl.FAULT_RESET, DriveControl.ENABLE)


def test_out_of_range_setpoint_raises_value_error_and_leaves_no_counter_gap():
    drive = WirearmDrive.from_config(CONFIG, 0)
    drive.command_frames(0.0, 0.0, True, 0.0)
    with pytest.raises(ValueError, match="velocity_ff_rad_s"):
        drive.command_frames(0.0, 99.0, True, 0.0)
    assert codec.decode_drive_command(drive.command_frames(0.0, 0.0, True, 0.0)[0]).counter == 1


def test_drive_status_freshness_follows_the_callers_clock():
    drive = WirearmDrive.from_config(CONFIG, 0)
    assert drive.status() is None
    assert drive.health(0.0).state is HealthState.STALE
    assert drive.handle(status(0), now=10.0)
    assert drive.health(10.0 + CONFIG.timing.drive_stale_after_s).state is HealthState.FRESH
    assert drive.health(10.0 + 2 * CONFIG.timing.drive_stale_after_s).state is HealthState.STALE
    reading = drive.status()
    assert reading is not None
    assert (reading.position_rad, reading.received_s) == (0.5, 10.0)


def test_drive_fault_bits_make_health_faulted():
    drive = WirearmDrive.from_config(CONFIG, 0)
    drive.handle(status(0, state=DriveState.FAULT, faults=DriveFault.OVERTEMPERATURE), 1.0)
    health = drive.health(1.0)
    assert health.state is HealthState.FAULTED
    assert "OVERTEMPERATURE" in health.detail


def test_drive_reports_how_far_behind_its_accepted_counter_is():
    drive = WirearmDrive.from_config(CONFIG, 0)
    for _ in range(5):
        drive.command_frames(0.0, 0.0, True, 0.0)  # counters 0..4
    drive.handle(status(0, accepted=2), 0.0)
    reading = drive.status()
    assert reading is not None and reading.command_lag == 2


def test_drive_status_is_the_frozen_reading_its_fields_make():
    drive = WirearmDrive.from_config(CONFIG, 0)
    drive.command_frames(0.0, 0.0, True, now=0.0)
    assert drive.handle(status(3, position=-0.25, velocity=1.5, faults=DriveFault.OVERCURRENT,
                               state=DriveState.FAULT), now=0.5)
    reading = drive.status()
    assert reading == DriveReading(-0.25, 1.5, DriveState.FAULT, DriveFault.OVERCURRENT, 0.5, 0)
    assert type(reading) is DriveReading and reading.state is DriveState.FAULT
    with pytest.raises(dataclasses.FrozenInstanceError):
        reading.position_rad = 0.0  # type: ignore[misc]
    assert dataclasses.replace(reading, command_lag=2).command_lag == 2


def test_counter_repeat_and_jump_are_rejected_and_counted():
    drive = WirearmDrive.from_config(CONFIG, 0)
    assert drive.handle(status(3), 0.0)
    assert not drive.handle(status(3), 0.001)  # replayed counter
    assert drive.handle(status(5), 0.002)  # one lost frame is tolerated (max_counter_step 2)
    assert not drive.handle(status(9, position=0.6), 0.003)  # 4 lost frames: a jump
    assert not drive.handle(status(10), 0.004)  # two frames after a jump: not yet followed
    assert drive.handle(status(11), 0.005)  # the third consecutive one re-synchronises
    health = drive.health(0.005)
    assert health.rejected == {RejectReason.COUNTER_REPEAT: 1, RejectReason.COUNTER_JUMP: 2}
    reading = drive.status()
    assert reading is not None and reading.position_rad == 0.5  # never the rejected 0.6


def test_a_repeated_counter_with_other_data_is_a_second_sender_and_faults_the_drive():
    drive = WirearmDrive.from_config(CONFIG, 0)
    assert drive.handle(status(3), 0.0)
    assert drive.handle(status(4, state=DriveState.ENABLED), 0.001)  # a forger's counter + 1
    assert not drive.handle(status(4, state=DriveState.FAULT), 0.002)  # the real frame
    assert drive.health(0.002).rejected == {RejectReason.COUNTER_CONFLICT: 1}
    assert drive.health_state(0.002) is HealthState.FAULTED  # whichever frame won
    assert "counter conflict" in drive.health(0.002).detail


def test_counter_resynchronises_after_a_stale_period():
    drive = WirearmDrive.from_config(CONFIG, 0)
    drive.handle(status(3), 0.0)
    assert drive.handle(status(3), 1.0)  # the drive rebooted: same counter, long after
    assert drive.health(1.0).rejected_total == 0


def test_implausible_drive_values_are_rejected():
    drive = WirearmDrive.from_config(CONFIG, 0)
    assert not drive.handle(status(0, position=310.0), 0.0)
    assert not drive.handle(status(1, velocity=31.0), 0.0)
    assert drive.status() is None
    assert drive.health(0.0).rejected == {RejectReason.OUT_OF_RANGE: 2}


def test_drive_ignores_frames_for_other_ids():
    drive = WirearmDrive.from_config(CONFIG, 0)
    assert not drive.handle(status(0, frame_id=IDS.drive_status[1]), 0.0)
    assert drive.health(0.0).accepted == 0


def test_make_drives_builds_one_wirearm_drive_per_configured_drive():
    drives = make_drives(CONFIG)
    assert [d.receive_ids() for d in drives] == [(0x051,), (0x052,)]
    assert all(isinstance(d, WirearmDrive) for d in drives)


def test_load_cell_reading_has_value_and_arrival_time():
    cell = LoadCell.from_config(CONFIG, 0)
    assert cell.handle(tension(0, 3.25), now=2.0)
    reading = cell.reading()
    assert reading is not None
    assert (reading.tension_n, reading.received_s, reading.saturated) == (3.25, 2.0, False)
    assert cell.health(2.0).state is HealthState.FRESH
    assert cell.health(2.1).state is HealthState.STALE


@pytest.mark.parametrize("newtons", [-5.1, 200.5])
def test_implausible_tension_never_becomes_a_reading(newtons):
    cell = LoadCell.from_config(CONFIG, 0)
    assert not cell.handle(tension(0, newtons), 0.0)
    assert cell.reading() is None
    assert cell.health(0.0).rejected == {RejectReason.OUT_OF_RANGE: 1}


def test_saturated_or_faulty_load_cell_is_faulted_with_the_flag_in_the_reading():
    cell = LoadCell.from_config(CONFIG, 1)
    cell.handle(tension(0, 150.0, TensionFlag.SATURATED, frame_id=IDS.tension[1]), 0.0)
    reading = cell.reading()
    assert reading is not None and reading.saturated and not reading.sensor_fault
    assert cell.health(0.0).state is HealthState.FAULTED
    cell.handle(tension(1, 2.0, frame_id=IDS.tension[1]), 0.001)
    assert cell.health(0.001).state is HealthState.FRESH


def test_corrupted_tension_is_rejected_as_bad_crc():
    cell = LoadCell.from_config(CONFIG, 0)
    good = tension(0, 2.0)
    bad = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:-1]) + b"\x00")
    assert not cell.handle(bad, 0.0)
    assert cell.health(0.0).rejected == {RejectReason.BAD_CRC: 1}


def jog(counter: int, rate: float = 0.5, deadman: bool = True) -> can.Message:
    return codec.encode_jog(IDS.jog, Jog(rate, deadman, counter))


def test_jog_rate_only_while_fresh_and_deadman_held():
    operator = OperatorInput.from_config(CONFIG)
    assert operator.jog(0.0).tip_angle_rate_rad_s == 0.0
    operator.handle(jog(0, 0.5), 1.0)
    assert operator.jog(1.05).tip_angle_rate_rad_s == 0.5
    stale = operator.jog(1.0 + CONFIG.timing.jog_stale_after_s + 1e-3)
    assert (stale.tip_angle_rate_rad_s, stale.deadman, stale.fresh) == (0.0, False, False)
    operator.handle(jog(1, 0.5, deadman=False), 2.0)
    released = operator.jog(2.0)
    assert (released.tip_angle_rate_rad_s, released.deadman, released.fresh) == (0.0, False, True)


def test_each_held_jog_frame_gives_its_own_rate():
    operator = OperatorInput.from_config(CONFIG)
    operator.handle(jog(0, 0.5), 0.0)
    first = operator.jog(0.001)
    assert (first.tip_angle_rate_rad_s, first.deadman, first.fresh) == (0.5, True, True)
    assert operator.jog(0.002) == first  # the same frame, the same reading
    operator.handle(jog(1, -0.25), 0.02)
    assert (operator.jog(0.021).tip_angle_rate_rad_s, operator.jog(0.021).deadman) == (-0.25, True)
    operator.handle(jog(2, 0.0, deadman=False), 0.04)
    operator.handle(jog(3, -0.25), 0.06)  # the same rate as before, held again
    assert operator.jog(0.061).tip_angle_rate_rad_s == -0.25 and operator.jog(0.061).deadman


def test_jog_beyond_the_rate_limit_is_rejected():
    operator = OperatorInput.from_config(CONFIG)
    assert not operator.handle(jog(0, 2.5), 0.0)
    assert operator.jog(0.0).tip_angle_rate_rad_s == 0.0
    assert operator.health(0.0).rejected == {RejectReason.OUT_OF_RANGE: 1}


def test_absolute_target_is_taken_once():
    operator = OperatorInput.from_config(CONFIG)
    assert operator.handle(codec.encode_target(IDS.target, Target(0.4, 0)), 0.0)
    assert operator.take_target() == pytest.approx(0.4)
    assert operator.take_target() is None
    assert not operator.handle(codec.encode_target(IDS.target, Target(3.2, 1)), 0.0)
    assert operator.take_target() is None


def test_estop_latches_until_explicitly_cleared():
    operator = OperatorInput.from_config(CONFIG)
    operator.handle(codec.encode_estop(IDS.estop, EStop(True, 7, 0)), 0.0)
    operator.handle(codec.encode_estop(IDS.estop, EStop(False, 7, 1)), 0.1)
    assert operator.estop_requested and operator.estop_source_node == 7
    operator.clear_estop()
    assert not operator.estop_requested


def test_corrupted_estop_is_counted_not_acted_on():
    operator = OperatorInput.from_config(CONFIG)
    good = codec.encode_estop(IDS.estop, EStop(True, 7, 0))
    operator.handle(can.Message(arbitration_id=IDS.estop, data=bytes(good.data[:2]) + b"\x00"),
                    0.0)
    assert not operator.estop_requested
    assert operator.health(0.0).rejected == {RejectReason.BAD_CRC: 1}


def test_rejection_counts_are_snapshots_that_later_rejections_do_not_change():
    counter = RejectionCounter("test")
    empty = counter.counts()
    counter.reject(RejectReason.BAD_CRC, 0.0)
    after_one = counter.counts()
    assert counter.counts() is after_one  # no new copy while nothing changed
    counter.reject(RejectReason.BAD_CRC, 0.1)
    counter.reject(RejectReason.WRONG_DLC, 0.2)
    assert empty == {}
    assert after_one == {RejectReason.BAD_CRC: 1}
    assert counter.counts() == {RejectReason.BAD_CRC: 2, RejectReason.WRONG_DLC: 1}
    with pytest.raises(TypeError):
        counter.counts()[RejectReason.BAD_CRC] = 0  # type: ignore[index]


def test_load_cell_tension_is_the_latest_valid_value_only():
    cell = LoadCell.from_config(CONFIG, 0)
    assert cell.tension_n() is None
    cell.handle(tension(0, 3.25), 0.0)
    cell.handle(tension(1, 500.0), 0.001)  # implausible: not used
    assert cell.tension_n() == 3.25
    cell.handle(tension(2, 4.5), 0.002)
    assert cell.tension_n() == 4.5


def test_health_state_is_the_state_of_health_for_drives_and_load_cells():
    """The loop asks only `health_state(now)`: it must agree with `health(now).state` when
    fresh, stale (never seen, and aged out) and faulted (device flags)."""
    drive = WirearmDrive.from_config(CONFIG, 0)
    cell = LoadCell.from_config(CONFIG, 0)
    seen = []
    steps = [
        (None, None, 0.0),
        (status(0), tension(0), 0.0),
        (status(1, state=DriveState.FAULT), tension(1, flags=TensionFlag.SATURATED), 0.001),
        (status(2, faults=DriveFault.OVERTEMPERATURE), tension(2, flags=TensionFlag.SENSOR_FAULT),
         0.002),
        (status(3), tension(3), 0.003),
        (None, None, 1.0),  # aged out
    ]
    for drive_frame, cell_frame, now in steps:
        if drive_frame is not None and cell_frame is not None:
            drive.handle(drive_frame, now)
            cell.handle(cell_frame, now)
        for device in (drive, cell):
            assert device.health_state(now) is device.health(now).state
        seen.append((drive.health_state(now), cell.health_state(now)))
    stale, fresh, faulted = HealthState.STALE, HealthState.FRESH, HealthState.FAULTED
    assert seen == [(stale, stale), (fresh, fresh), (faulted, faulted), (faulted, faulted),
                    (fresh, fresh), (stale, stale)]
