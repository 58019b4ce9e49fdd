"""The fault paths of the closed loop that a review found open, in lock-step.

Each test is the reviewer's scenario: a drive that drops out while FAULT is latched, a RESET
while the e-stop is still pressed, a driver that raises inside the cycle, STOP then RUN, an
e-stop on top of a fault.
"""

from __future__ import annotations

import can
import pytest

from drivers import DriveReading, WirearmDrive, make_drives
from drivers.config import BusConfig, DriveConfig
from drivers.drives.cia402.states import State402
from drivers.drives.odrive.codec import AxisState
from drivers.drives.registry import drive_protocol
from drivers.teleop_script import OperatorFrames
from drivers.wirearm_codec import (
    ControllerCommand,
    ControllerCommandKind,
    DriveControl,
    DriveState,
    EStop,
    Target,
    decode_drive_command,
    encode_controller_command,
    encode_estop,
    encode_target,
)
from firmware_host.apps.lockstep_loop import (
    LockstepLoop,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from sim.cia402_slave import Cia402Slave
from sim.odrive_node import OdriveNode
from tests.loop_support import (
    BUS,
    CONTROL,
    IDS,
    PERIOD_S,
    STARTED_S,
    StartedLoops,
    make_loop,
    no_weight,
    run,
)

pytestmark = pytest.mark.slow  # every test here is a lock-step closed-loop run



def _command(kind: ControllerCommandKind, counter: int) -> can.Message:
    return encode_controller_command(IDS.command, ControllerCommand(kind, counter))


def _drop_out(loop: LockstepLoop, protocol: str) -> None:
    """Drive 1 switches itself off with no fault bits (safe torque off, a local stop)."""
    device = loop.plant.protocol_devices[0]
    if isinstance(device, Cia402Slave):
        device.state = State402.SWITCH_ON_DISABLED
    else:
        assert isinstance(device, OdriveNode), protocol
        device.axis_state = AxisState.IDLE
    device.link.command(DriveControl.DISABLE, loop.cycle_index * loop.period_s)


def _standard_drives(protocol: str) -> BusConfig:
    node_ids = drive_protocol(protocol).default_node_ids  # ids that fit beside ours
    return BusConfig(drives=tuple(  # type: ignore[arg-type]
        DriveConfig(node_id=node, protocol=protocol) for node in node_ids))


@pytest.mark.parametrize("protocol", ["cia402", "odrive"])
def test_a_drive_that_drops_out_in_run_faults_and_is_not_switched_back_on(
        protocol: str) -> None:
    with make_loop(bus=_standard_drives(protocol)) as loop:
        run(loop, 2.5)
        assert loop.executive.machine.state is State.RUN
        _drop_out(loop, protocol)
        after = run(loop, 1.0)
        motors = [drive.state for drive in loop.plant.drives]
    assert loop.executive.machine.fault_reason is FaultReason.DRIVE_FAULT
    assert all(r.state is State.FAULT for r in after.reports[len(after.reports) // 2:])
    # The back-end would walk it back up within a few ms if it were still asked to enable.
    assert motors == [DriveState.DISABLED, DriveState.ENABLED]  # the healthy one holds


@pytest.mark.parametrize("protocol", ["cia402", "odrive"])
def test_a_drive_that_drops_out_while_fault_holds_stays_off(protocol: str) -> None:
    """Both drives hold after a load-cell fault; then one drops out: it must not be walked
    back into operation (its hold ended), while the other keeps holding."""
    with make_loop(bus=_standard_drives(protocol), faults=["loadcell-silent@2.6"]) as loop:
        run(loop, 3.0)
        assert loop.executive.machine.fault_reason is FaultReason.LOADCELL_STALE
        assert [d.state for d in loop.plant.drives] == [DriveState.ENABLED] * 2
        _drop_out(loop, protocol)
        run(loop, 1.0)
        motors = [drive.state for drive in loop.plant.drives]
    assert loop.executive.machine.fault_reason is FaultReason.LOADCELL_STALE
    assert motors == [DriveState.DISABLED, DriveState.ENABLED]


def test_the_move_back_to_zero_becomes_a_hold_when_a_drive_drops_out(
        started_loops: StartedLoops) -> None:
    frames = OperatorFrames(IDS)
    loop, _ = started_loops.fork(sim=no_weight())  # at 2.5 s
    with loop:
        for cycle in range(500):  # jog a long way, then the pendant dies: JOG_LOST
            if cycle % 10 == 0:
                loop.send_operator(frames.jog(0.5, True))
            run(loop, PERIOD_S)
        for _ in range(round(0.5 / PERIOD_S)):  # JOG_LOST is due within 80 ms + P
            if loop.executive.machine.fault_reason is FaultReason.JOG_LOST:
                break
            run(loop, PERIOD_S)
        assert loop.executive.machine.fault_reason is FaultReason.JOG_LOST
        run(loop, 5 * PERIOD_S)  # a few cycles on the way back to the zero
        at_drop = loop.executive.controller.last_command_rad
        loop.plant.drives[0].state = DriveState.DISABLED  # drops out (safe torque off)
        trace = run(loop, 1.5)
        zero = loop.executive.controller.pulley_zero_rad
    assert at_drop is not None and zero is not None
    final = trace.reports[-1].output
    assert final is not None
    slew_step = CONTROL.safe_slew_rad_s * PERIOD_S
    # The other pulley stops where it was (within the cycle it took to see the drop-out)
    # instead of pulling the arm on alone toward a zero it was still far from.
    assert abs(final.pulley_command_rad[1] - at_drop[1]) <= 2 * slew_step
    assert abs(at_drop[1] - zero[1]) > 20 * slew_step
    tensions = [t for r in trace.reports for t in r.tension_n if t is not None]
    assert max(tensions) < CONTROL.max_tension_n


@pytest.mark.parametrize("protocol", ["cia402", "wirearm"])
def test_shutdown_disables_the_drives_with_no_cycle_after_it(protocol: str) -> None:
    bus = BUS if protocol == "wirearm" else _standard_drives(protocol)
    with make_loop(bus=bus) as loop:
        run(loop, 2.5)
        now = loop.cycle_index * loop.period_s
        loop.executive.shutdown(now)
        loop.advance_world(now + 0.01)  # the plant hears the last frames; no cycle follows
        motors = [drive.state for drive in loop.plant.drives]
    assert motors == [DriveState.DISABLED] * 2


def test_reset_is_refused_while_the_estop_is_pressed_and_taken_after_release(
        started_loops: StartedLoops) -> None:
    loop, _ = started_loops.fork()  # at 2.5 s
    with loop:
        loop.send_operator(encode_estop(IDS.estop, EStop(True, 9, 0)))
        run(loop, 0.2)
        loop.send_operator(_command(ControllerCommandKind.RESET, 0))
        refused = run(loop, 0.5)
        resets_refused = loop.executive.resets_refused
        for k in range(3):  # a maintained release: 3 advancing frames over 40 ms
            loop.send_operator(encode_estop(IDS.estop, EStop(False, 9, 1 + k)))
            run(loop, 0.02)
        run(loop, 0.04)
        loop.send_operator(_command(ControllerCommandKind.RESET, 1))
        after = run(loop, 4.0)
    assert all(r.state is State.ESTOP for r in refused.reports)
    assert resets_refused == 1 and loop.executive.resets_refused == 1
    assert after.reports[-1].state is State.RUN


class _StatusFails(WirearmDrive):
    """A driver whose status() raises once `failing` is set (a driver bug)."""

    failing = False

    def status(self) -> DriveReading | None:
        if self.failing:
            raise RuntimeError("driver bug in status()")
        return super().status()


def test_a_driver_raising_in_the_cycle_faults_and_shutdown_still_disables_both() -> None:
    broken = _StatusFails.from_config(BUS, 0)
    assert isinstance(broken, _StatusFails)
    with make_loop(drives=[broken, make_drives(BUS)[1]]) as loop:
        run(loop, 2.6)
        broken.failing = True
        report, _ = loop.step()  # must not raise
        listener = loop.open_listener()
        try:
            loop.executive.shutdown(loop.cycle_index * loop.period_s)
            sent = [decode_drive_command(msg) for msg in iter(lambda: listener.recv(0.0), None)
                    if msg.arbitration_id in IDS.drive_command]
        finally:
            listener.shutdown()
    assert report.state is State.FAULT and report.fault is FaultReason.CONTROL_ERROR
    assert [command.control for command in sent] == [DriveControl.DISABLE] * 2


def test_a_drive_whose_state_cannot_be_read_is_disabled_and_the_other_still_holds() -> None:
    broken = _StatusFails.from_config(BUS, 0)
    assert isinstance(broken, _StatusFails)
    with make_loop(drives=[broken, make_drives(BUS)[1]],
                   faults=["loadcell-silent@2.6"]) as loop:
        run(loop, 3.0)
        assert loop.executive.machine.fault_reason is FaultReason.LOADCELL_STALE
        broken.failing = True
        trace = run(loop, 0.3)
        motors = [drive.state for drive in loop.plant.drives]
    assert all(r.state is State.FAULT for r in trace.reports)
    assert motors == [DriveState.DISABLED, DriveState.ENABLED]


def test_stop_then_run_does_not_resume_the_old_goal(started_loops: StartedLoops) -> None:
    loop, _ = started_loops.fork()  # at 2.5 s
    with loop:
        start_rad = loop.executive.targets.target_rad
        loop.send_operator(encode_target(IDS.target, Target(start_rad + 0.8, 0)))
        run(loop, 0.5)  # on its way, at up to 0.5 rad/s
        loop.send_operator(_command(ControllerCommandKind.STOP, 0))
        run(loop, 0.2)
        stopped_rad = loop.executive.targets.target_rad
        loop.send_operator(_command(ControllerCommandKind.RUN, 1))
        resumed = run(loop, 1.0)
    assert stopped_rad < start_rad + 0.5
    assert resumed.reports[-1].state is State.RUN
    assert loop.executive.targets.target_rad == pytest.approx(stopped_rad, abs=1e-9)


def test_an_estop_pressed_in_fault_keeps_the_fault_reason(started_loops: StartedLoops) -> None:
    loop, _ = started_loops.fork(faults=["loadcell-silent@2.6"])
    with loop:
        run(loop, 3.0 - STARTED_S)
        assert loop.executive.machine.fault_reason is FaultReason.LOADCELL_STALE
        loop.send_operator(encode_estop(IDS.estop, EStop(True, 9, 0)))
        trace = run(loop, 0.3)
    assert trace.reports[-1].state is State.ESTOP
    assert trace.reports[-1].fault is FaultReason.LOADCELL_STALE
    # The heartbeat carries the first reason, as the docs say.
    assert (State.ESTOP.value, FaultReason.LOADCELL_STALE.value) in trace.heartbeats
