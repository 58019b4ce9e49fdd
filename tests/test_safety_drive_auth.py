"""Authenticated wirearm drive commands (drivers.command_auth): a frame on a drive's command id
that passes the CRC and the counter no longer moves the drive while auth is on."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import cantools
import pytest

from drivers import wirearm_codec as codec
from drivers.busload import bus_load
from drivers.command_auth import MAX_HELD, CommandVerifier
from drivers.config import AuthConfig, FrameIds
from drivers.dbc import render_dbc
from drivers.drives.wirearm import WirearmDrive
from drivers.operator_auth import FrameSigner, OperatorKeyError, wall_clock_ms
from drivers.wirearm_codec import DriveCommand, DriveControl
from firmware_host.core.state_machine import FaultReason, State
from sim.config import DriveSimConfig
from sim.devices import SimDrive
from tests.loop_support import BUS
from tests.test_safety_auth import DRIVE_KEYS, auth_bus, signed_loop
from tests.test_safety_commands import Attack, run_attacked

COMMAND_ID, DRIVE_AUTH_ID = 0x022, 0x02A
DOC = Path(__file__).resolve().parent.parent / "docs" / "safety.md"
KEY = DRIVE_KEYS[1]


def command(position_rad: float, counter: int, control: DriveControl = DriveControl.ENABLE,
            frame_id: int = COMMAND_ID) -> can.Message:
    return codec.encode_drive_command(frame_id, DriveCommand(position_rad, 0.0, control,
                                                             counter))


def test_the_drive_auth_frame_of_a_command_is_exactly_these_bytes() -> None:
    frame, tag = FrameSigner(KEY, DRIVE_AUTH_ID, start_freshness=0x01020304).signed(
        command(0.125, 3))
    assert bytes(frame.data).hex() == "48e8010000003169"  # the DriveCommand, unchanged
    assert tag.arbitration_id == DRIVE_AUTH_ID and not tag.is_extended_id
    # freshness u32 LE | HMAC-SHA256(key, 22 00 | 08 | payload | 04 03 02 01)[:4]
    assert bytes(tag.data).hex() == "04030201" + "4a9fd14c"


def test_the_default_ids_put_each_drive_auth_after_its_command() -> None:
    ids = FrameIds(dataclasses.replace(BUS, auth=AuthConfig(enabled=True, key_file="k")))
    assert ids.drive_auth == (0x029, 0x02A)
    assert 0x029 in ids.plant_receive_ids() and 0x029 not in ids.controller_receive_ids()
    assert FrameIds(BUS).drive_auth == (None, None)  # auth off: no tags on the bus
    cia402 = dataclasses.replace(BUS, auth=AuthConfig(enabled=True, key_file="k"), drives=(
        BUS.drives[0].on_protocol("cia402", 1), BUS.drives[1]))
    assert FrameIds(cia402).drive_auth == (None, 0x02A)  # its firmware verifies no tag


def test_the_dbc_of_an_authenticated_bus_decodes_the_tag_frames() -> None:
    db = cantools.database.load_string(render_dbc(dataclasses.replace(
        BUS, auth=AuthConfig(enabled=True, key_file="k"))), database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    assert {m.name: m.frame_id for m in db.messages}.items() >= {
        "Auth": 0x033, "DriveAuth1": 0x029, "DriveAuth2": 0x02A}.items()
    _, tag = FrameSigner(KEY, DRIVE_AUTH_ID, start_freshness=0x01020304).signed(
        command(0.125, 3))
    assert db.decode_message(DRIVE_AUTH_ID, bytes(tag.data)) == {"freshness": 0x01020304,
                                                          "tag": 0x4CD19F4A}
    assert "DriveAuth1" not in render_dbc(BUS)  # the committed DBC (auth off) has none


def test_with_auth_a_wirearm_drive_signs_every_command_with_its_own_key(
        tmp_path: Path) -> None:
    bus = auth_bus(tmp_path)
    drive = WirearmDrive.from_config(bus, 1)
    frames = drive.command_frames(0.5, 0.0, True, 0.0)
    assert [f.arbitration_id for f in frames] == [COMMAND_ID, DRIVE_AUTH_ID]
    floor = wall_clock_ms() - 5000  # the signer starts at the wall clock in ms
    verifier = CommandVerifier(KEY, freshness_floor=floor)
    verifier.hold(frames[0])
    assert verifier.verify(frames[1]) is frames[0]
    other = CommandVerifier(DRIVE_KEYS[0], freshness_floor=floor)  # drive 1's key: not its tag
    other.hold(frames[0])
    assert other.verify(frames[1]) is None
    unprotected = tmp_path / "drive2.key"
    unprotected.chmod(0o644)
    with pytest.raises(OperatorKeyError, match=r"auth\.drive_key_files\[1\] .* chmod 600"):
        WirearmDrive.from_config(bus, 1)
    missing = dataclasses.replace(bus, auth=dataclasses.replace(bus.auth,
                                                                drive_key_files=("", "")))
    with pytest.raises(OperatorKeyError, match=r"auth\.drive_key_files\[0\]: needed"):
        WirearmDrive.from_config(missing, 0)


def enabled_drive(verifier: CommandVerifier | None, signer: FrameSigner) -> SimDrive:
    """A simulated drive past start-up, enabled at 0 rad by two (signed) commands."""
    drive = SimDrive(DriveSimConfig(), 0x052, verifier=verifier)
    drive.advance(0.06, 0.06)
    for counter, control in ((0, DriveControl.DISABLE), (1, DriveControl.ENABLE)):
        deliver(drive, signer.signed(command(0.0, counter, control)), 0.06)
    assert drive.state is codec.DriveState.ENABLED
    return drive


def deliver(drive: SimDrive, frames: list[can.Message], now: float) -> None:
    for frame in frames:
        if frame.arbitration_id == DRIVE_AUTH_ID:
            drive.handle_auth(frame, now)
        else:
            drive.handle(frame, now)


def test_a_valid_crc_command_without_its_tag_never_moves_the_drive() -> None:
    """Issue 17's bench, auth on: a garbage frame on drive 2's command id passed the CRC-8 with
    the next counter (ENABLE to 1,377 rad) and the drive latched FOLLOWING_ERROR. A drive that
    verifies tags holds it, takes the real command that follows, and refuses replays."""
    signer = FrameSigner(KEY, DRIVE_AUTH_ID, start_freshness=1000)
    forged = codec.encode_drive_command(COMMAND_ID, DriveCommand(1376.926784, -20.176,
                                                                 DriveControl.ENABLE, 2))
    unsigned = enabled_drive(None, signer)
    unsigned.handle(forged, 0.062)
    unsigned.advance(0.002, 0.064)
    assert unsigned.faults & codec.DriveFault.FOLLOWING_ERROR  # today's drive

    verifier = CommandVerifier(KEY, freshness_floor=999)
    drive = enabled_drive(verifier, signer)
    recorded = signer.signed(command(0.01, 2))
    deliver(drive, [forged, *recorded], 0.062)  # the forgery first, then the real pair
    drive.advance(0.002, 0.064)
    assert drive.state is codec.DriveState.ENABLED and drive.setpoint_rad == 0.01
    deliver(drive, [forged, *recorded], 0.066)  # the pair again: a replay
    deliver(drive, [forged] * (MAX_HELD + 1), 0.066)  # a burst: still only held
    drive.advance(0.002, 0.068)
    assert drive.setpoint_rad == 0.01 and drive.commands_accepted == 3
    assert verifier.verified == 3 and verifier.rejected == 1
    assert verifier.unauthenticated >= 2


def forged_drive_command(at_s: float) -> Attack:
    """At `at_s`, drive 2's next command forged: the garbage frame of the bench (ENABLE to
    1,377 rad), its counter the heard one + 1, a valid CRC, sent before the controller's."""
    counter = [0]
    sent = [False]

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        for msg in heard:
            if msg.arbitration_id == COMMAND_ID:
                counter[0] = codec.decode_drive_command(msg).counter
        if now < at_s or sent[0]:
            return []
        sent[0] = True
        return [codec.encode_drive_command(COMMAND_ID, DriveCommand(
            1376.926784, -20.176, DriveControl.ENABLE, codec.next_counter(counter[0])))]
    return attack


@pytest.mark.slow
def test_a_forged_drive_command_faults_the_arm_without_auth_and_does_nothing_with_it(
        tmp_path: Path) -> None:
    script = "wait 6"
    states, faults = {}, {}
    for name, bus in (("off", BUS), ("on", auth_bus(tmp_path))):
        with signed_loop(bus, script, sign=name == "on") as loop:
            out = run_attacked(loop, 5.0, forged_drive_command(4.0))
            states[name] = [r.state for r in out["reports"]]
            faults[name] = (loop.executive.machine.fault_reason, loop.plant.drives[1].faults)
            verifier = loop.plant.drives[1].verifier
    assert states["off"][-1] is State.FAULT  # today: the forged setpoint latched the drive
    assert faults["off"] == (FaultReason.DRIVE_FAULT, codec.DriveFault.FOLLOWING_ERROR)
    assert State.RUN in states["on"][:1990]
    assert all(s is State.RUN for s in states["on"][1990:])  # from 3.98 s to the end
    assert faults["on"] == (FaultReason.NONE, codec.DriveFault.NONE)
    assert verifier is not None and verifier.verified > 2000 and verifier.unauthenticated >= 1


@pytest.mark.parametrize(("rate_hz", "frames", "percent"), [(250, 2060, 26.6), (500, 4060, 52.6),
                                                            (1000, 8060, 104.6)])
def test_the_bus_load_of_signed_drive_commands_is_the_documented_one(
        rate_hz: int, frames: int, percent: float) -> None:
    load = bus_load(rate_hz, signed_drive_commands=True)
    assert load.frames_per_s == frames
    assert load.percent_of_bitrate == pytest.approx(percent)
    assert f"{load.percent_of_bitrate:.1f} %" in DOC.read_text(encoding="utf-8")
