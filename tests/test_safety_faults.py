"""Fault bits that mean faults, and a bus-off that follows the bus (issue 17, finding 6)."""

from __future__ import annotations

import can
import pytest

from drivers.dispatch import CAN_ERR_BUSOFF
from drivers.wirearm_codec import (
    ControllerCommand,
    ControllerCommandKind,
    encode_controller_command,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from tests.loop_support import (
    IDS,
    STARTED_S,
    StartedLoops,
)
from tests.test_safety_commands import Attack, run_attacked

pytestmark = pytest.mark.slow  # lock-step runs of seconds under attack

ATTACK_S = 4.0  # in RUN by then


def once_at(t_s: float, frames: list[can.Message]) -> Attack:
    sent = [False]

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        del heard
        if now >= t_s and not sent[0]:
            sent[0] = True
            return frames
        return []
    return attack


def test_one_garbage_frame_on_our_command_id_is_a_warning_not_a_fault(
        started_loops: StartedLoops) -> None:
    garbage = can.Message(arbitration_id=IDS.drive_command[0], data=bytes(8),
                          is_extended_id=False)
    loop, _ = started_loops.fork()  # at 2.5 s
    with loop:
        out = run_attacked(loop, ATTACK_S + 0.5 - STARTED_S, once_at(ATTACK_S, [garbage]))
        assert {r.state for r in out["reports"] if r.time_s > ATTACK_S} == {State.RUN}
        drive = loop.executive.drives[0]
        assert drive.warning_frames > 0  # type: ignore[attr-defined]
        assert "COMMAND_REJECTED" in drive.health(ATTACK_S + 0.5).detail


def test_a_forged_bus_off_error_frame_does_not_latch_through_reset(
        started_loops: StartedLoops) -> None:
    error = can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8),
                        is_extended_id=False)
    reset = encode_controller_command(IDS.command,
                                      ControllerCommand(ControllerCommandKind.RESET, 0))
    loop, _ = started_loops.fork()  # at 2.5 s
    with loop:
        first = run_attacked(loop, ATTACK_S + 0.5 - STARTED_S, once_at(ATTACK_S, [error]))
        assert not loop.executive.reader.bus_off  # real traffic followed: not off the bus
        loop.send_operator(reset)
        after = run_attacked(loop, 4.0, lambda now, heard: [])
    faults = {r.fault for r in first["reports"] if r.time_s > ATTACK_S}
    assert faults <= {FaultReason.NONE, FaultReason.BUS_OFF}
    assert after["reports"][-1].state is State.RUN
