"""Counter supervision across staleness: a sender that only repeats one frame never comes back.

A repeated counter is never new data (AUTOSAR E2E profile 1), however long it repeats: a hung
load cell or a gateway replaying its last buffer must go stale and stay stale.
"""

from __future__ import annotations

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.config import BusConfig, FrameIds
from drivers.health import HealthState, RejectReason
from drivers.jog import OperatorInput
from drivers.loadcell import LoadCell
from drivers.wirearm_codec import (
    COUNTER_MODULO,
    ControllerCommand,
    ControllerCommandKind,
    EStop,
    Jog,
    Tension,
    TensionFlag,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from tests.loop_support import (
    STARTED_S,
    StartedLoops,
)

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)
STALE_S = CONFIG.timing.tension_stale_after_s
LOOP_S = 0.002  # 500 Hz


def tension(counter: int, newtons: float = 10.0) -> can.Message:
    return codec.encode_tension(IDS.tension[0], Tension(newtons, TensionFlag.NONE, counter))


def jog(counter: int, rate: float = 1.0, deadman: bool = True) -> can.Message:
    return codec.encode_jog(IDS.jog, Jog(rate, deadman, counter))


def feed_stream(cell: LoadCell, counters: range, t: float) -> float:
    for k in counters:
        assert cell.handle(tension(k % COUNTER_MODULO), t)
        t += LOOP_S
    return t


def test_load_cell_repeating_one_frame_goes_stale_and_stays_stale():
    cell = LoadCell.from_config(CONFIG, 0)
    t = feed_stream(cell, range(50), 0.0)
    frozen = tension(50 % COUNTER_MODULO, newtons=33.0)  # one last new frame, then only it
    states = []
    for _ in range(5000):  # 10 s of the same frame at 500 Hz
        cell.handle(frozen, t)
        states.append(cell.health_state(t))
        t += LOOP_S
    fresh = states.count(HealthState.FRESH)
    assert fresh <= round(STALE_S / LOOP_S) + 1  # the frame's own freshness window only
    assert all(s is HealthState.STALE for s in states[fresh:])
    health = cell.health(t)
    assert health.accepted == 51
    assert health.rejected == {RejectReason.COUNTER_REPEAT: 4999}


def test_after_a_freeze_only_a_counter_advance_resynchronises_across_the_wrap():
    cell = LoadCell.from_config(CONFIG, 0)
    t = feed_stream(cell, range(16), 0.0)  # last counter 15
    for _ in range(100):  # frozen at 15 for 0.2 s (its last frame, repeated): never accepted
        assert not cell.handle(tension(15), t)
        t += LOOP_S
    assert cell.health_state(t) is HealthState.STALE
    assert cell.handle(tension(0, newtons=12.0), t)  # 15 -> 0 is an advance of 1
    assert cell.health_state(t) is HealthState.FRESH
    assert cell.tension_n() == 12.0


def test_after_a_freeze_a_jump_costs_three_frames_then_the_stream_is_back():
    cell = LoadCell.from_config(CONFIG, 0)
    t = feed_stream(cell, range(14, 20), 0.0)  # counters 14, 15, 0, 1, 2, 3
    for _ in range(50):
        assert not cell.handle(tension(3), t)
        t += LOOP_S
    assert not cell.handle(tension(9), t)  # a jump: remembered, not used
    assert not cell.handle(tension(9), t + LOOP_S)  # and repeating it is still not new
    assert not cell.handle(tension(10), t + 2 * LOOP_S)  # a pair after a jump is not followed
    assert cell.handle(tension(11, newtons=11.0), t + 3 * LOOP_S)
    assert cell.tension_n() == 11.0


def test_a_replayed_pair_never_resynchronises_while_the_real_sender_goes_on():
    """Finding 5: two consecutive recorded frames after a jump got the second accepted."""
    cell = LoadCell.from_config(CONFIG, 0)
    t = feed_stream(cell, range(0, 4), 0.0)  # real counters 0..3
    real = 4
    for _ in range(40):
        replay_start = (real + 6) % COUNTER_MODULO  # an old recording, far off the live counter
        assert not cell.handle(tension(replay_start, newtons=99.0), t)
        assert not cell.handle(tension((replay_start + 1) % COUNTER_MODULO, newtons=99.0), t)
        assert cell.handle(tension(real % COUNTER_MODULO), t + LOOP_S / 2)  # the real one
        real += 1
        t += LOOP_S
    assert cell.tension_n() != 99.0


@pytest.mark.slow
def test_replayed_tension_faults_loadcell_stale_in_lock_step(started_loops: StartedLoops):
    """The plant's load cell 1 stops at 3 s and its last frame is replayed every cycle."""
    loop, startup = started_loops.fork(faults=["loadcell-silent@3"])  # at 2.5 s
    with loop:
        listener = loop.open_listener()
        try:
            last: can.Message | None = None
            reports = list(startup.reports)
            for _ in range(round((4.0 - STARTED_S) / loop.period_s)):
                if last is not None and loop.cycle_index * loop.period_s >= 3.0 - 1e-9:
                    loop.send_operator(last)
                report, _ = loop.step()
                reports.append(report)
                while (msg := listener.recv(timeout=0.0)) is not None:
                    if msg.arbitration_id == IDS.tension[0] and report.time_s < 3.0:
                        last = msg
        finally:
            listener.shutdown()
    fault_at = next(r.time_s for r in reports if r.state is State.FAULT)
    assert loop.executive.machine.fault_reason is FaultReason.LOADCELL_STALE
    assert 0.0 <= fault_at - 3.0 <= STALE_S + 2 * loop.period_s + 1e-9, fault_at - 3.0
    assert reports[-1].state is State.FAULT


def test_frozen_jog_with_deadman_stops_jogging_but_every_estop_copy_still_stops():
    op = OperatorInput.from_config(CONFIG)
    stale_s = CONFIG.timing.jog_stale_after_s
    t = 0.0
    for k in range(5):
        assert op.handle(jog(k), t)
        t += 0.02
    frozen = jog(5)
    stop = codec.encode_estop(IDS.estop, EStop(True, 9, 7))
    jogging = 0
    for i in range(5000):  # 10 s at 500 Hz; the stuck gateway repeats every 20 ms
        if i % 10 == 0:
            op.handle(frozen, t)
            op.handle(stop, t)  # a repeated e-stop press is still an e-stop request
            op.clear_estop()
        reading = op.jog(t)
        jogging += reading.deadman and reading.tip_angle_rate_rad_s != 0.0
        t += LOOP_S
    assert jogging <= round(stale_s / LOOP_S) + 1  # the last new frame's window only
    assert not op.jog(t).deadman
    assert op.estop_presses == 500


def test_replayed_command_is_taken_once_but_the_same_frame_after_silence_counts():
    op = OperatorInput.from_config(CONFIG)
    reset = codec.encode_controller_command(
        IDS.command, ControllerCommand(ControllerCommandKind.RESET, 0))
    taken = []
    for i in range(250):  # 5 s of one frame every 20 ms (a gateway replaying it)
        op.handle(reset, i * 0.02)
        taken.append(op.take_command())
    assert taken.count(ControllerCommandKind.RESET) == 1
    # An event is sent once: after silence, a new jog-tool run (counters from 0 again) counts.
    assert op.handle(reset, 10.0)
    assert op.take_command() is ControllerCommandKind.RESET
