"""The controller (`wirearm run`) and the simulated plant (`wirearm sim`) as separate processes on
vcan0 (issue 6), one of them killed mid-run: a killed plant faults the controller; a killed
controller trips the drives' own watchdog. The loop closing over the kernel's CAN stack, and
bad frames from a third process rejected, counted and survived, are test_vcan_clean_stop.py's
(one run for both).

This process watches the controller's heartbeat (0x070) and the drives' status frames on a
socket of its own, read continuously by a thread. Timing is relaxed for emulated guests (see
tests/vcan/closed_loop.py); bounds are generous and no latency is asserted.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from drivers.wirearm_codec import (
    DriveFault,
    DriveState,
    DriveStatus,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from tests.vcan.closed_loop import (
    EXIT_S,
    FAULT_S,
    Beat,
    BusWatch,
    Child,
    Loop,
    LoopConfigs,
    exact_filters,
    start_loop,
    wait_for,
    write_loop_configs,
)
from tests.vcan.conftest import BusFactory
from tests.vcan.processes import ProcessGroup

ORDER = (State.STARTUP, State.WAIT_DEVICES, State.PRETENSION, State.READY, State.RUN)
# A dead plant shows as stale data, or, when a watchdog on the frozen data expires before the
# (TCG-relaxed, 1 s) freshness windows, as a pulley or a tension that no longer follows, or as
# a slack wire when the last tension frozen is a dip (the plant ticks at ~50 Hz under TCG and
# its slack-side wire dips towards 0 N).
STALE_REASONS = (FaultReason.DRIVE_STALE, FaultReason.LOADCELL_STALE,
                 FaultReason.FOLLOWING_ERROR, FaultReason.TENSION_TRACKING,
                 FaultReason.SLACK_WIRE)
HOLD_S = 3.0  # how long RUN must last, or a fault must persist


@pytest.fixture
def configs(tmp_path: Path, vcan0: str) -> LoopConfigs:
    return write_loop_configs(tmp_path, vcan0)


@pytest.fixture
def watch(open_bus: BusFactory, configs: LoopConfigs) -> Iterator[BusWatch]:
    ids = configs.frame_ids()
    watched = (ids.heartbeat, *ids.drive_status)
    bus = open_bus(can_filters=exact_filters(watched))
    reader = BusWatch(bus, ids.heartbeat)
    yield reader
    reader.close()  # before open_bus shuts the bus down


@pytest.fixture
def loop(
    processes: ProcessGroup,
    configs: LoopConfigs,
    watch: BusWatch,
    open_bus: BusFactory,
    tmp_path: Path,
    vcan0: str,
) -> Loop:
    """The controller and the plant running, the controller in RUN (see `start_loop`)."""
    command_bus = open_bus(can_filters=exact_filters([configs.frame_ids().command]))
    return start_loop(processes, configs, watch, command_bus, vcan0, tmp_path)


def stop(child: Child) -> dict[str, Any]:
    """SIGTERM the controller; it ends its loop, exits 0 and prints its JSON summary."""
    ProcessGroup.kill(child.proc, signal.SIGTERM)
    out, _ = child.proc.communicate(timeout=EXIT_S)
    assert child.proc.returncode == 0, child.describe()
    lines = out.strip().splitlines()
    assert lines, f"no JSON summary on stdout\n{child.describe()}"
    summary: dict[str, Any] = json.loads(lines[-1])
    return summary


def test_plant_killed_mid_run_faults_the_controller(loop: Loop) -> None:
    """SIGKILL the plant: its frames stop, the controller's devices go stale, its heartbeat
    reports FAULT with a stale-device reason; the controller process keeps running in FAULT."""
    time.sleep(1.0)
    ProcessGroup.kill(loop.plant.proc)
    killed_at = time.monotonic()
    assert loop.plant.proc.wait(timeout=EXIT_S) == -signal.SIGKILL

    def faulted() -> Beat | None:
        return next((b for b in loop.watch.beats(killed_at) if b.state is State.FAULT), None)

    fault = wait_for("a FAULT heartbeat after the plant was killed", faulted, FAULT_S,
                     loop.children, loop.watch, must_run=[loop.controller])
    print(f"FAULT ({fault.fault.name}) {fault.at_s - killed_at:.2f} s after the kill")
    assert fault.fault in STALE_REASONS

    time.sleep(HOLD_S)
    after = loop.watch.beats(fault.at_s)
    assert len(after) >= HOLD_S * 10 / 4, "the controller stopped sending heartbeats"
    assert {(b.state, b.fault) for b in after} == {(State.FAULT, fault.fault)}
    summary = stop(loop.controller)
    assert (summary["final_state"], summary["fault_reason"]) == ("FAULT", fault.fault.name)


def test_controller_killed_mid_run_trips_the_drive_watchdogs(loop: Loop) -> None:
    """SIGKILL the controller: no more commands, so each simulated drive's own watchdog latches
    COMMAND_TIMEOUT and the drive reports FAULT (and holds) within its timeout."""
    time.sleep(1.0)
    ProcessGroup.kill(loop.controller.proc)
    killed_at = time.monotonic()
    assert loop.controller.proc.wait(timeout=EXIT_S) == -signal.SIGKILL

    def timed_out() -> list[DriveStatus] | None:
        statuses = loop.drive_statuses(killed_at)
        ok = statuses is not None and all(s.state is DriveState.FAULT for s in statuses)
        return statuses if ok else None

    statuses = wait_for("both drives in FAULT after the controller was killed", timed_out,
                        FAULT_S, loop.children, loop.watch, must_run=[loop.plant])
    print(f"drives in FAULT {time.monotonic() - killed_at:.2f} s after the kill")
    assert all(s.faults & DriveFault.COMMAND_TIMEOUT for s in statuses), statuses
    time.sleep(max(0.0, killed_at + 3.0 - time.monotonic()))
    assert not loop.watch.beats(killed_at + 1.0), "heartbeats from a killed controller"
    assert loop.plant.running(), loop.plant.describe()
