"""Authenticated operator frames (optional): a truncated HMAC in a second frame."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.config import AuthConfig, BusConfig, FrameIds
from drivers.jog import OperatorInput
from drivers.operator_auth import (
    FrameAuthenticator,
    FrameSigner,
    OperatorKeyError,
    load_key,
)
from drivers.teleop_script import (
    OPERATOR_NODE_ID,
    OperatorFrames,
    parse_jog_script,
    scheduled_frames,
)
from drivers.wirearm_codec import ControllerCommandKind, EStop, Jog
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.state_machine import State
from tests.loop_support import ARM, BUS, CONTROL, IDS, SIM
from tests.test_safety_commands import Attack, run_attacked

SPREAD_OVER_WORKERS = True  # one lock-step run per test, none shared (tests/conftest.py)
KEY = bytes(range(32))
AUTH_ID = 0x033


def key_file(tmp_path: Path, mode: int = 0o600, key: bytes = KEY) -> Path:
    path = tmp_path / "pendant.key"
    path.write_text(key.hex() + "\n", encoding="ascii")
    path.chmod(mode)
    return path


def test_the_key_file_must_be_readable_by_its_user_only(tmp_path: Path) -> None:
    assert load_key(key_file(tmp_path)) == KEY
    with pytest.raises(OperatorKeyError, match=r"mode 0644 .* chmod 600"):
        load_key(key_file(tmp_path, 0o644))
    with pytest.raises(OperatorKeyError, match="at least 16"):
        load_key(key_file(tmp_path, key=b"short"))
    with pytest.raises(OperatorKeyError, match=r"auth\.key_file"):
        load_key(tmp_path / "missing.key")


def test_an_unprotected_key_stops_the_controller_at_start_up(tmp_path: Path) -> None:
    config = dataclasses.replace(BUS, auth=AuthConfig(enabled=True,
                                                      key_file=str(key_file(tmp_path, 0o640))))
    with pytest.raises(OperatorKeyError, match="lets others read"):
        OperatorInput.from_config(config)


def authenticator(floor: int = 1000) -> FrameAuthenticator:
    return FrameAuthenticator({OPERATOR_NODE_ID: KEY}, AUTH_ID,
                              (IDS.jog, IDS.target, IDS.command, IDS.estop), IDS.estop,
                              freshness_floor=floor)


def test_a_signed_frame_verifies_once_and_a_tampered_or_replayed_one_never() -> None:
    signer = FrameSigner(KEY, AUTH_ID, start_freshness=5000)
    frame, tag = signer.signed(codec.encode_jog(IDS.jog, Jog(0.3, True, 1)))
    assert tag.arbitration_id == AUTH_ID and len(tag.data) == 8
    auth = authenticator()
    assert auth.hold(frame)
    assert auth.verify(tag) is frame
    assert auth.hold(frame) and auth.verify(tag) is None  # the same pair again: a replay
    forged = codec.encode_jog(IDS.jog, Jog(2.0, True, 2))
    assert auth.hold(forged) and auth.verify(signer.signed(frame)[1]) is None  # not its tag
    other_key = FrameSigner(bytes(32), AUTH_ID, start_freshness=6000)
    assert auth.hold(forged) and auth.verify(other_key.signed(forged)[1]) is None
    assert auth.verified == 1 and auth.rejected == 3


def test_a_frame_signed_before_the_start_up_window_is_refused() -> None:
    old = FrameSigner(KEY, AUTH_ID, start_freshness=900)
    frame, tag = old.signed(codec.encode_jog(IDS.jog, Jog(0.3, True, 1)))
    auth = authenticator(floor=1000)
    assert auth.hold(frame) and auth.verify(tag) is None


def test_a_press_needs_no_tag_and_a_release_does() -> None:
    auth = authenticator()
    assert not auth.hold(codec.encode_estop(IDS.estop, EStop(True, OPERATOR_NODE_ID, 1)))
    assert auth.hold(codec.encode_estop(IDS.estop, EStop(False, OPERATOR_NODE_ID, 2)))


DRIVE_KEYS = (bytes(range(100, 132)), bytes(range(200, 232)))


def auth_bus(tmp_path: Path) -> BusConfig:
    """Auth on: the pendant's key and each wirearm drive's (drivers.command_auth)."""
    drive_keys = []
    for index, key in enumerate(DRIVE_KEYS):
        path = tmp_path / f"drive{index + 1}.key"
        path.write_text(key.hex(), encoding="ascii")
        path.chmod(0o600)
        drive_keys.append(str(path))
    return dataclasses.replace(BUS, auth=AuthConfig(
        enabled=True, key_file=str(key_file(tmp_path)),
        drive_key_files=(drive_keys[0], drive_keys[1])))


def signed_loop(bus: BusConfig, script: str, *, sign: bool = True) -> LockstepLoop:
    signer = FrameSigner(KEY, bus.auth.auth_id) if sign else None
    frames = OperatorFrames(FrameIds(bus), signer=signer)
    steps = parse_jog_script(script, bus.limits)
    return LockstepLoop(ARM, CONTROL, bus, SIM,
                        operator_frames=list(scheduled_frames(steps, frames, until_s=60.0)))



def forged_reset_after(start_s: float) -> Attack:
    """From `start_s`, a RESET every 20 ms with a valid CRC and an advancing counter read off
    the bus, but no tag (the forger has no key)."""
    counter = [0]

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        for msg in heard:
            if msg.arbitration_id == IDS.command:
                counter[0] = codec.decode_controller_command(msg).counter
        if now < start_s or round(now / 0.002) % 10:
            return []
        counter[0] = (counter[0] + 1) % codec.COUNTER_MODULO
        return [codec.encode_controller_command(IDS.command, codec.ControllerCommand(
            ControllerCommandKind.RESET, counter[0]))]
    return attack


@pytest.mark.slow
def test_signed_pendant_runs_the_arm_and_a_forged_reset_cannot_restart_it(
        tmp_path: Path) -> None:
    """The pendant presses its e-stop and releases it (signed); a forger then sends RESETs. With
    authentication the arm stays stopped; without it (the same frames) it restarts."""
    script = "wait 3; jog 0.2 for 0.5; estop; wait 0.5; release; wait 3"
    results = {}
    for name, bus in (("on", auth_bus(tmp_path)), ("off", BUS)):
        with signed_loop(bus, script, sign=name == "on") as loop:
            out = run_attacked(loop, 7.0, forged_reset_after(4.3))
        results[name] = [r.state for r in out["reports"]]
        if name == "on":
            assert loop.executive.operator.auth is not None
            assert loop.executive.operator.auth.verified > 100
    on, off = results["on"], results["off"]
    assert State.RUN in on[:1750]  # signed frames run the arm: pretension, auto-run, jog
    assert on[-1] is State.ESTOP  # forged RESETs are refused without a tag
    assert off[-1] is State.RUN  # the same forgery restarts an arm without authentication


@pytest.mark.slow
def test_unsigned_frames_do_nothing_with_authentication_on(tmp_path: Path) -> None:
    """A pendant without the key: its jog never moves the target and its releases never count
    (its presses still stop the arm)."""
    with signed_loop(auth_bus(tmp_path), "wait 3; jog 0.3 for 1.0; estop; wait 0.3; release; "
                     "reset; wait 2", sign=False) as loop:
        out = run_attacked(loop, 7.0, lambda now, heard: [])
        operator = loop.executive.operator
    targets = {round(r.output.target_tip_angle_rad, 9) for r in out["reports"]
               if r.output is not None and r.state is State.RUN}
    assert len(targets) == 1  # the jog never moved it
    assert out["reports"][-1].state is State.ESTOP  # pressed, never released
    assert operator.estop_asserted
