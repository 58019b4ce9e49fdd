"""The maintained e-stop against replays and lost frames (issue 17, finding 1)."""

from __future__ import annotations

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.config import FrameIds
from drivers.estop import EStopSupervisor
from drivers.teleop_script import (
    OPERATOR_NODE_ID,
    OperatorFrames,
    parse_jog_script,
    scheduled_frames,
)
from drivers.wirearm_codec import (
    ControllerCommandKind,
    EStop,
)
from firmware_host.apps.lockstep_loop import (
    LockstepLoop,
)
from firmware_host.core.cycle_report import (
    CycleReport,
)
from firmware_host.core.state_machine import (
    State,
)
from tests.loop_support import (
    ARM,
    BUS,
    CONTROL,
    IDS,
    SIM,
    STARTED_S,
    StartedLoops,
    make_loop,
)
from tests.test_safety_commands import run_attacked

pytestmark = pytest.mark.slow  # lock-step runs of seconds under attack

PRESS_S = 3.0
HOLD_SCRIPT = f"wait {PRESS_S}; estop; wait 4"  # the operator presses and keeps it pressed


def recordings() -> tuple[dict[int, can.Message], dict[int, can.Message]]:
    """A recorded session of the pendant: a release and a RESET for every counter value."""
    frames = OperatorFrames(FrameIds(BUS))
    releases = {codec.decode_estop(m).counter: m for m in (frames.estop(False) for _ in range(16))}
    resets = {codec.decode_controller_command(m).counter: m
              for m in (frames.command(ControllerCommandKind.RESET) for _ in range(16))}
    return releases, resets


def states_after_press(reports: list[CycleReport]) -> set[State]:
    return {r.state for r in reports if r.time_s > PRESS_S + 0.1}


def test_a_replayed_release_and_reset_cannot_restart_under_a_held_estop(
        started_loops: StartedLoops) -> None:
    """The attacker sees the live e-stop counter and replays a release with the next counter
    (the real pressed frame then looks like a repeat), then a recorded RESET, every period."""
    releases, resets = recordings()

    live = [0]  # the pendant's last e-stop counter the attacker saw

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        live[0] = next((codec.decode_estop(m).counter for m in reversed(heard)
                        if m.arbitration_id == IDS.estop), live[0])
        if now < PRESS_S + 0.1:
            return []
        # every RESET counter: one of them is "last + 1"
        return [releases[(live[0] + 1) % 16], *resets.values()]

    loop, _ = started_loops.fork(script=HOLD_SCRIPT)  # at 2.5 s: the attack starts later
    with loop:
        out = run_attacked(loop, PRESS_S + 2.0 - STARTED_S, attack)
    assert states_after_press(out["reports"]) == {State.ESTOP}


def test_a_replayed_burst_of_consecutive_releases_and_a_reset_cannot_restart(
        started_loops: StartedLoops) -> None:
    """Three recorded releases with advancing counters in one burst, then RESET."""
    releases, resets = recordings()

    live = [0]

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        live[0] = next((codec.decode_estop(m).counter for m in reversed(heard)
                        if m.arbitration_id == IDS.estop), live[0])
        if now < PRESS_S + 0.1:
            return []
        return [*(releases[(live[0] + k) % 16] for k in (1, 2, 3)), *resets.values()]

    loop, _ = started_loops.fork(script=HOLD_SCRIPT)  # at 2.5 s: the attack starts later
    with loop:
        out = run_attacked(loop, PRESS_S + 2.0 - STARTED_S, attack)
    assert states_after_press(out["reports"]) == {State.ESTOP}


def test_a_real_release_then_reset_still_restarts() -> None:
    with make_loop(script=f"wait {PRESS_S}; estop; wait 0.5; release; reset; wait 5") as loop:
        out = run_attacked(loop, PRESS_S + 5.0, lambda now, heard: [])
    states = [r.state for r in out["reports"] if r.time_s > PRESS_S + 0.1]
    assert states[0] is State.ESTOP and states[-1] is State.RUN


def test_a_single_lost_estop_frame_is_not_a_missed_estop() -> None:
    steps = parse_jog_script(HOLD_SCRIPT, BUS.limits)
    frames = list(scheduled_frames(steps, OperatorFrames(FrameIds(BUS)), until_s=10.0))
    first_press = next(i for i, (_, m) in enumerate(frames)
                       if m.arbitration_id == IDS.estop and codec.decode_estop(m).stop)
    del frames[first_press]  # lost on the bus
    with LockstepLoop(ARM, CONTROL, BUS, SIM, operator_frames=frames) as loop:
        run = loop.run(PRESS_S + 0.5)
    stopped_s = next(r.time_s for r in run.reports if r.state is State.ESTOP)
    assert stopped_s - PRESS_S <= 0.045  # the next tick's frame, 20 ms later


def test_the_pendant_stream_lost_is_a_stop() -> None:
    steps = parse_jog_script("wait 3", BUS.limits)
    frames = list(scheduled_frames(steps, OperatorFrames(FrameIds(BUS)), until_s=3.5))
    with LockstepLoop(ARM, CONTROL, BUS, SIM, operator_frames=frames) as loop:
        run = loop.run(4.0)
    last_frame_s = frames[-1][0]
    stopped_s = next(r.time_s for r in run.reports if r.state is State.ESTOP)
    assert 0.0 < stopped_s - last_frame_s <= BUS.timing.estop_stale_after_s + 0.01
    assert loop.executive.operator.estop_pressed_by == [OPERATOR_NODE_ID]


# -- the supervisor alone ------------------------------------------------------------------------

def estop(stop: bool, counter: int, node: int = 7) -> tuple[EStop, can.Message]:
    value = EStop(stop, node, counter % 16)
    return value, codec.encode_estop(IDS.estop, value)


def supervisor() -> EStopSupervisor:
    return EStopSupervisor(max_counter_step=2, stale_after_s=0.1, maintained_nodes=(7,))


def feed(sup: EStopSupervisor, stop: bool, counter: int, now: float) -> None:
    sup.handle(*estop(stop, counter), now)


def test_a_release_needs_three_advancing_frames_over_40_ms() -> None:
    sup = supervisor()
    feed(sup, True, 0, 0.0)
    feed(sup, False, 1, 0.02)
    feed(sup, False, 2, 0.04)
    assert sup.pressed_by == {7}
    feed(sup, False, 3, 0.06)
    assert sup.pressed_by == set()


def test_a_burst_of_releases_in_one_drain_is_no_release() -> None:
    sup = supervisor()
    feed(sup, True, 0, 0.0)
    for k in range(1, 6):
        feed(sup, False, k, 0.02)
    assert sup.pressed_by == {7}


def test_a_pressed_frame_in_between_starts_the_release_again() -> None:
    sup = supervisor()
    feed(sup, True, 0, 0.0)
    feed(sup, False, 1, 0.02)
    feed(sup, False, 2, 0.04)
    feed(sup, True, 3, 0.05)  # the real pendant, still pressed
    feed(sup, False, 4, 0.06)
    feed(sup, False, 5, 0.08)
    assert sup.pressed_by == {7}


def test_a_repeated_counter_with_other_data_presses() -> None:
    sup = supervisor()
    feed(sup, False, 0, 0.0)
    feed(sup, False, 1, 0.02)
    feed(sup, True, 1, 0.03)  # same counter, other data: a second sender
    assert sup.pressed_by == {7} and sup.conflicts == 1


def test_a_maintained_node_falling_silent_presses_and_needs_a_release_again() -> None:
    sup = supervisor()
    feed(sup, False, 0, 0.0)
    sup.supervise(0.05)
    assert sup.pressed_by == set()
    sup.supervise(0.2)
    assert sup.pressed_by == {7} and sup.streams_lost == 1
    feed(sup, False, 1, 0.30)
    feed(sup, False, 2, 0.32)
    feed(sup, False, 3, 0.34)
    assert sup.pressed_by == set()
