"""Bounded commands against a node that forges drive status (issue 17, findings 2 and 4).

The attacker is a third bus end in the lock-step loop: after the plant has sent its frames of
a period, it sends its own (valid CRC, counter = the real one + 1), then the controller drains.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.health import HealthState
from drivers.wirearm_codec import (
    DriveControl,
    DriveState,
    DriveStatus,
)
from firmware_host.apps.lockstep_loop import (
    LockstepLoop,
)
from firmware_host.core.command_guard import (
    CommandGuard,
)
from firmware_host.core.cycle_inputs import (
    DeviceSnapshot,
)
from firmware_host.core.state_machine import (
    State,
)
from tests.loop_support import BUS, CONTROL, IDS, make_loop

Attack = Callable[[float, list[can.Message]], list[can.Message]]


def run_attacked(loop: LockstepLoop, seconds: float, attack: Attack) -> dict[str, list[Any]]:
    """Step `loop` with `attack` sending after the plant each period; what came out."""
    listener = loop.open_listener()
    attacker = loop.open_listener(receive_ids=())
    out: dict[str, list[Any]] = {"reports": [], "truths": [], "commands": []}
    sent: set[tuple[int, bytes]] = set()  # the listener hears the attacker too: not real
    try:
        for _ in range(round(seconds / loop.period_s)):
            loop.cycle_index += 1
            now = loop.cycle_index * loop.period_s
            truth = loop.advance_world(now)
            heard = []
            while (msg := listener.recv(timeout=0.0)) is not None:
                if (msg.arbitration_id, bytes(msg.data)) not in sent:
                    heard.append(msg)
            for frame in attack(now, heard):
                sent.add((frame.arbitration_id, bytes(frame.data)))
                attacker.send(frame)
            report = loop.executive.cycle(now, loop.period_s)
            out["reports"].append(report)
            out["truths"].append(truth)
            out["commands"].append((now, heard, truth))
    finally:
        listener.shutdown()
        attacker.shutdown()
    return out


def forge_status(offset_rad: float = 0.0, mask_fault: bool = False,
                 drive_index: int = 0) -> Attack:
    """Each real status of the drive, followed by a forged one: counter + 1, position moved
    by `offset_rad`, and with `mask_fault` a FAULT reported as ENABLED without faults."""
    status_id = IDS.drive_status[drive_index]

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        del now
        forged = []
        for msg in heard:
            if msg.arbitration_id != status_id:
                continue
            real = codec.decode_drive_status(msg)
            fake = dataclasses.replace(
                real, position_rad=real.position_rad + offset_rad,
                counter=(real.counter + 1) % codec.COUNTER_MODULO)
            if mask_fault and real.state is DriveState.FAULT:
                fake = dataclasses.replace(fake, state=DriveState.ENABLED,
                                           faults=codec.DriveFault.NONE)
            forged.append(codec.encode_drive_status(status_id, fake))
        return forged
    return attack


def test_a_forged_status_off_the_real_position_never_becomes_the_first_command() -> None:
    """Finding 2: a status 0.9 rad off made the first pretension command, 33 N real tension."""
    with make_loop() as loop:
        out = run_attacked(loop, 3.0, forge_status(offset_rad=0.9))
    peak_n = max(float(max(t.cell_tension_n)) for t in out["truths"])
    assert peak_n < CONTROL.over_tension_fault_n, peak_n
    # Every ENABLE that went out was near where the real pulley was.
    worst = 0.0
    for _, heard, truth in out["commands"]:
        for msg in heard:
            for index, command_id in enumerate(IDS.drive_command):
                if msg.arbitration_id == command_id:
                    command = codec.decode_drive_command(msg)
                    if command.control is DriveControl.ENABLE:
                        worst = max(worst, abs(command.position_rad - truth.pulley_rad[index]))
    assert worst < 0.25, worst


def test_a_masked_drive_fault_is_detected_and_the_drive_is_never_enabled_in_fault() -> None:
    """Finding 4: forged ENABLED statuses masked a real drive fault for 2.4 s, and in FAULT the
    faulted drive was commanded ENABLE for 661 cycles."""
    fault_s = 4.0
    with make_loop(faults=[f"motor-fault@{fault_s}:device=1"]) as loop:
        out = run_attacked(loop, fault_s + 1.0, forge_status(mask_fault=True))
    reports = out["reports"]
    faulted = next(r.time_s for r in reports if r.time_s > fault_s and r.state is State.FAULT)
    assert faulted - fault_s < 0.05, faulted
    enabled_in_fault = 0
    for (now, heard, _), report in zip(out["commands"], reports, strict=True):
        if now <= faulted + loop.period_s:
            continue
        for msg in heard:
            if (msg.arbitration_id == IDS.drive_command[0]
                    and codec.decode_drive_command(msg).control is DriveControl.ENABLE):
                enabled_in_fault += 1
        del report
    assert enabled_in_fault == 0


class FakeDrive:
    """Just what the guard reads of a drive: its health and its last status."""

    name = "fake"

    def __init__(self, position_rad: float, state: DriveState = DriveState.ENABLED,
                 health: HealthState = HealthState.FRESH) -> None:
        self.position_rad, self.state, self.health = position_rad, state, health

    def health_state(self, now: float) -> HealthState:
        del now
        return self.health

    def status(self) -> DriveStatus:
        return DriveStatus(self.position_rad, 0.0, self.state, codec.DriveFault.NONE, 0, 0)


def guard_for(*drives: FakeDrive) -> CommandGuard:
    return CommandGuard(drives, CONTROL)  # type: ignore[arg-type]


def test_the_first_enabled_command_starts_at_the_measured_position_and_is_rate_limited() -> None:
    drive = FakeDrive(1.0)
    guard = guard_for(drive, FakeDrive(0.0))
    dt = CONTROL.period_s
    step = CONTROL.pulley_velocity_limit_rad_s * dt
    setpoint, enable = guard.bound(0, 50.0, True, dt, 0.0)  # finding 2's 50 rad setpoint
    assert enable and setpoint == pytest.approx(1.0 + step)
    setpoint, enable = guard.bound(0, 50.0, True, dt, dt)
    assert enable and setpoint == pytest.approx(1.0 + 2 * step)
    assert guard.limited == 2


@pytest.mark.parametrize("drive", [
    FakeDrive(0.0, state=DriveState.FAULT),
    FakeDrive(0.0, health=HealthState.STALE),
    FakeDrive(0.0, health=HealthState.FAULTED),
])
def test_an_untrusted_drive_is_never_commanded_enable(drive: FakeDrive) -> None:
    guard = guard_for(drive, FakeDrive(0.0))
    assert guard.bound(0, 0.0, True, CONTROL.period_s, 0.0) == (0.0, False)
    assert guard.enables_refused == 1


def test_an_enable_with_a_setpoint_off_the_measured_position_is_sent_as_disable() -> None:
    drive = FakeDrive(0.0)
    guard = guard_for(drive, FakeDrive(0.0))
    dt = CONTROL.period_s
    for k in range(200):  # the setpoint runs away at the rate limit; the drive does not move
        _, enable = guard.bound(0, 10.0, True, dt, k * dt)
        if not enable:
            break
    assert not enable
    assert k * CONTROL.pulley_velocity_limit_rad_s * dt <= guard.enable_offset_rad + 1e-6


def test_travel_is_bounded_around_where_the_enable_period_began() -> None:
    drive = FakeDrive(0.0)
    guard = guard_for(drive, FakeDrive(0.0))
    dt = 1.0  # a long period: the rate bound alone would allow 6 rad
    for _ in range(20):
        setpoint, _ = guard.bound(0, 1e3, True, dt, 0.0)
        drive.position_rad = setpoint  # a drive that follows
    assert drive.position_rad == pytest.approx(guard.travel_window_rad)
    assert BUS.limits.pulley_position_limit_rad > guard.travel_window_rad


def test_odrive_and_our_status_positions_must_be_continuous() -> None:
    """Finding 2's spoofed position, on the other protocols' status too: a jump further than
    the velocity limit allows since the last accepted frame is rejected (`discontinuous`)."""
    from drivers.drives.odrive.codec import EncoderEstimates, encode_encoder_estimates
    from drivers.drives.odrive.drive import OdriveDrive, odrive_settings
    from drivers.drives.wirearm import WirearmDrive
    from drivers.health import RejectReason
    from tests.protocol_helpers import bus_config

    odrive = OdriveDrive("drive1", odrive_settings(bus_config("odrive", (10, 11)), 0))
    assert odrive.handle(encode_encoder_estimates(10, EncoderEstimates(0.0, 0.0)), 0.0)
    # 0.9 rad of pulley (gear 1) after 2 ms: beyond 30 rad/s x (2 + 5) ms
    assert not odrive.handle(encode_encoder_estimates(10, EncoderEstimates(0.9 / 6.2832, 0.0)),
                             0.002)
    assert odrive.handle(encode_encoder_estimates(10, EncoderEstimates(0.9 / 6.2832, 0.0)),
                         1.0)  # and after a second it is a motion the limit allows
    ours = WirearmDrive.from_config(BUS, 0)
    status = DriveStatus(0.0, 0.0, DriveState.ENABLED, codec.DriveFault.NONE, 0, 0)
    assert ours.handle(codec.encode_drive_status(IDS.drive_status[0], status), 0.0)
    jumped = dataclasses.replace(status, position_rad=0.9, counter=1)
    assert not ours.handle(codec.encode_drive_status(IDS.drive_status[0], jumped), 0.002)
    assert ours.health(0.002).rejected == {RejectReason.DISCONTINUOUS: 1}


def _snapshot_of(*drives: FakeDrive) -> DeviceSnapshot:
    """What the read phase would have seen of these drives (load cells fresh)."""
    fresh = HealthState.FRESH
    first, second = drives
    return DeviceSnapshot(load_cell_health=(fresh, fresh),
                          drive_health=(first.health, second.health), tension_n=(2.0, 2.0),
                          bus_off=False, jog_fresh=False, jog_deadman=False,
                          drive_states=(first.state, second.state),
                          pulley_angle_rad=(first.position_rad, second.position_rad))


@pytest.mark.parametrize("seen", [
    FakeDrive(0.0, state=DriveState.FAULT),
    FakeDrive(0.0, health=HealthState.STALE),
])
def test_the_guard_judges_a_drive_on_the_cycles_snapshot(seen: FakeDrive) -> None:
    """Read once: a drive the snapshot saw untrusted is refused, whatever it says by now."""
    guard = guard_for(FakeDrive(0.0), FakeDrive(0.0))
    snapshot = _snapshot_of(seen, FakeDrive(0.0))
    assert guard.bound(0, 0.0, True, CONTROL.period_s, 0.0, snapshot) == (0.0, False)
    trusted = _snapshot_of(FakeDrive(0.25), FakeDrive(0.0))
    setpoint, enable = guard_for(FakeDrive(9.0), FakeDrive(0.0)).bound(
        0, 0.25, True, CONTROL.period_s, 0.0, trusted)
    assert enable and setpoint == 0.25  # measured from the snapshot's 0.25, not the drive's 9
