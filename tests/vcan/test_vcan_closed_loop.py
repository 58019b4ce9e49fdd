"""The controller (`wirearm run`) and the simulated plant (`wirearm sim`) as separate processes on
vcan0 (issue 6): the loop closes over the kernel's CAN stack; a plant killed mid-run faults the
controller; a controller killed mid-run trips the drives' own watchdog; bad frames from a third
process are rejected, counted and survived; the controller's kernel filters keep other IDs out.

This process watches the controller's heartbeat (0x070) and the drives' status frames on a
socket of its own, read continuously by a thread. Timing is relaxed for emulated guests (see
tests/vcan/closed_loop.py); bounds are generous and no latency is asserted.

Each start-up of the two programs costs most of a minute in an emulated guest, so the tests
that leave the loop running until a clean stop share one run (`shared`: RUN held, bad frames
injected, SIGTERM), each asserting on its phase of it; the two that kill a program have their
own.
"""

from __future__ import annotations

import json
import random
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import can
import pytest
from can.interfaces.socketcan import SocketcanBus

from drivers.wirearm_codec import (
    DriveFault,
    DriveState,
    DriveStatus,
    Tension,
    TensionFlag,
    encode_tension,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from tests.vcan.closed_loop import (
    EXIT_S,
    FAULT_S,
    STARTUP_S,
    WATCHDOG_S,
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
from tests.vcan.conftest import REPO, BusFactory, require_vcan0
from tests.vcan.helpers import recv_all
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

#: A child that sends the frames given as KIND:ID:HEX (KIND data, remote or error) on a channel,
#: one every INTERVAL seconds, then prints "done". Only python-can: it starts in seconds.
INJECT = """
import sys, time
import can
from can.interfaces.socketcan import SocketcanBus
channel, interval = sys.argv[1], float(sys.argv[2])
bus = SocketcanBus(channel=channel)
for spec in sys.argv[3:]:
    kind, ident, data = spec.split(":")
    bus.send(can.Message(arbitration_id=int(ident, 16), is_extended_id=False,
                         data=bytes.fromhex(data), is_remote_frame=kind == "remote",
                         is_error_frame=kind == "error"))
    time.sleep(interval)
bus.shutdown()
print("done", flush=True)
"""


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


T = TypeVar("T")


@dataclass(frozen=True)
class Held:
    """RUN held for HOLD_S: the heartbeats of the start-up before it and during it."""

    startup: list[Beat]  # from the start-up that reached RUN (after its last RESET, if any)
    held_from_s: float
    held: list[Beat]
    enabled: list[DriveStatus] | None  # both drives' status read during the hold
    seen: str  # the bus and the children's logs at its end, for failure messages


@dataclass(frozen=True)
class Injected:
    """A third process's bad frames (`bad_frames`), one every 0.1 s, while in RUN."""

    returncode: int | None
    out: str
    err: str
    bystander_frames: int  # frames on IDs the controller filters out, read by a bystander
    during: list[Beat]  # the controller's heartbeats from the injection's start
    seen: str  # the bus and the children's logs at its end, for failure messages


@dataclass(frozen=True)
class Stopped:
    """The controller SIGTERMed: its summary, then the drives once the watchdog had time."""

    summary: dict[str, Any]
    quiet: list[DriveStatus] | None  # both drives' status 2 watchdog periods after DISABLED


class SharedRun:
    """One controller+plant run for the tests that leave it running until a clean stop. Its
    phases (`held`, `injected`, `stopped`) run once each, in that order, when a test first
    asks for one (a test run alone still gets every phase before its own); a phase that
    failed fails every test that asks for it, with the same error."""

    def __init__(self, loop: Loop, processes: ProcessGroup, channel: str,
                 open_bus: Callable[..., can.BusABC]) -> None:
        self.loop = loop
        self._processes = processes
        self._channel = channel
        self._open_bus = open_bus
        self._done: dict[str, object] = {}

    def _once(self, name: str, phase: Callable[[], T]) -> T:
        if name not in self._done:
            try:
                self._done[name] = phase()
            except BaseException as err:  # pytest.fail raises an OutcomeException
                self._done[name] = err
                raise
        value = self._done[name]
        if isinstance(value, BaseException):
            raise value
        return value  # type: ignore[return-value]

    def held(self) -> Held:
        return self._once("held", self._hold)

    def injected(self) -> Injected:
        self.held()
        return self._once("injected", self._inject)

    def stopped(self) -> Stopped:
        self.injected()
        return self._once("stopped", self._stop)

    def describe(self) -> str:
        return "\n".join([self.loop.watch.describe(),
                          *(c.describe() for c in self.loop.children)])

    def _hold(self) -> Held:
        loop = self.loop
        held_from = time.monotonic()
        startup = [b for b in loop.watch.beats(loop.clean_since_s) if b.at_s < held_from]
        time.sleep(HOLD_S)
        return Held(startup, held_from, loop.watch.beats(held_from),
                    loop.drive_statuses(held_from), self.describe())

    def _inject(self) -> Injected:
        frames, unknown = bad_frames(self.loop)
        bystander = self._open_bus(can_filters=exact_filters(unknown))
        injected_from = time.monotonic()
        injector = self._processes.start_python(INJECT, self._channel, "0.1", *frames)
        out, err = injector.communicate(timeout=STARTUP_S)
        time.sleep(1.0)  # let the controller drain the last ones
        seen = len(recv_all(bystander, count=12, timeout=30))
        return Injected(injector.returncode, out, err, seen,
                        self.loop.watch.beats(injected_from), self.describe())

    def _stop(self) -> Stopped:
        loop = self.loop
        stopped_at = time.monotonic()
        summary = stop(loop.controller)

        def disabled() -> list[DriveStatus] | None:
            statuses = loop.drive_statuses(stopped_at)
            ok = statuses is not None and all(s.state is DriveState.DISABLED for s in statuses)
            return statuses if ok else None

        wait_for("both drives DISABLED after the controller stopped", disabled, FAULT_S,
                 loop.children, loop.watch, must_run=[loop.plant])
        time.sleep(2 * WATCHDOG_S + 1.0)  # a drive left ENABLED would time out by now
        return Stopped(summary, loop.drive_statuses(time.monotonic() - 0.5))


def bad_frames(loop: Loop) -> tuple[list[str], list[int]]:
    """INJECT's frame specs: corrupt frames on the tension ID (a flipped CRC byte, another
    cell's CRC, a short DLC), remote and error frames, frames on 4 IDs the controller does
    not use, shuffled; and those 4 IDs."""
    ids = loop.ids
    cell1, cell2 = ids.tension
    good = bytes(encode_tension(cell1, Tension(2.0, TensionFlag.NONE, 5)).data)
    flipped = good[:-1] + bytes([good[-1] ^ 0x5A])  # the CRC byte
    replayed = bytes(encode_tension(cell2, Tension(2.0, TensionFlag.NONE, 5)).data)  # CRC of 0x042
    unknown = [i for i in (cell2 + 1, ids.drive_status[-1] + 1, 0x123, 0x7FF)
               if i not in ids.controller_receive_ids()]
    assert len(unknown) == 4
    frames = (
        [f"data:{cell1:x}:{flipped.hex()}"] * 5
        + [f"data:{cell1:x}:{replayed.hex()}"] * 5
        + [f"data:{cell1:x}:{good[:-1].hex()}"] * 5  # wrong DLC
        + [f"remote:{cell1:x}:"] * 2
        + ["error:4:0004000000000000"]  # CAN_ERR_CRTL, RX warning: not a bus-state change
        + [f"data:{i:x}:0102030405060708" for i in unknown] * 3
    )
    random.Random(6).shuffle(frames)  # kinds mixed; one every 0.1 s among the plant's frames
    return frames, unknown


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SharedRun]:
    """The run `SharedRun` shares (module-wide: the function fixtures above are per test)."""
    channel = require_vcan0()
    log_dir = tmp_path_factory.mktemp("shared-loop")
    configs = write_loop_configs(log_dir, channel)
    ids = configs.frame_ids()
    processes = ProcessGroup(cwd=REPO)
    buses: list[can.BusABC] = []

    def open_bus(**kwargs: Any) -> can.BusABC:
        bus = SocketcanBus(channel=channel, **kwargs)
        buses.append(bus)
        return bus

    watch = BusWatch(open_bus(can_filters=exact_filters((ids.heartbeat, *ids.drive_status))),
                     ids.heartbeat)
    try:
        command_bus = open_bus(can_filters=exact_filters([ids.command]))
        loop = start_loop(processes, configs, watch, command_bus, channel, log_dir)
        yield SharedRun(loop, processes, channel, open_bus)
    finally:
        watch.close()
        processes.stop_all()
        for bus in buses:
            bus.shutdown()


def test_controller_and_plant_processes_close_the_loop(shared: SharedRun) -> None:
    """Start-up runs WAIT_DEVICES -> PRETENSION -> (READY ->) RUN over vcan0 and RUN lasts; a
    SIGTERM stops the controller cleanly: it disables the drives, whose watchdog stays quiet."""
    held = shared.held()
    beats = held.startup
    beats = beats[next(i for i, b in enumerate(beats) if b.state is not State.FAULT):]
    seen = [b.state for i, b in enumerate(beats) if i == 0 or b.state is not beats[i - 1].state]
    assert seen == [s for s in ORDER if s in seen], f"out of order: {[s.name for s in seen]}"
    assert State.PRETENSION in seen
    assert all(b.fault is FaultReason.NONE for b in beats)

    assert len(held.held) >= HOLD_S * 10 / 4, "the 10 Hz heartbeat stalled"
    assert {(b.state, b.fault) for b in held.held} == {(State.RUN, FaultReason.NONE)}, held.seen
    cycles = [b.cycle for b in held.held]
    assert cycles == sorted(cycles) and cycles[-1] > cycles[0]
    assert held.enabled is not None
    assert [(s.state, s.faults) for s in held.enabled] == [(DriveState.ENABLED,
                                                            DriveFault.NONE)] * 2

    stopped = shared.stopped()
    summary = stopped.summary
    assert (summary["final_state"], summary["fault_reason"]) == ("RUN", "NONE"), summary
    assert summary["cycles"] > 0
    assert stopped.quiet is not None, shared.loop.plant.describe()
    assert [(s.state, s.faults) for s in stopped.quiet] == [(DriveState.DISABLED,
                                                             DriveFault.NONE)] * 2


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


def test_bad_frames_from_a_third_process_are_rejected_and_counted(shared: SharedRun) -> None:
    """Occasional corrupt frames on the tension ID, remote and error frames, frames on IDs the
    controller does not use: it stays in RUN and its summary counts each kind. IDs outside its
    kernel filter never reach its socket at all (no unknown_id), though they were on the bus."""
    injected = shared.injected()
    assert (injected.returncode, injected.out.strip()) == (0, "done"), injected.err
    assert injected.bystander_frames == 12, "unknown IDs were not on the bus"
    assert injected.during, "no heartbeats during the injection"
    assert {(b.state, b.fault) for b in injected.during} == {(State.RUN, FaultReason.NONE)}, (
        injected.seen)

    summary = shared.stopped().summary
    assert (summary["final_state"], summary["fault_reason"]) == ("RUN", "NONE"), summary
    rejected = summary["rejections"]
    assert rejected["loadcell1"].get("bad_crc") == 10, rejected
    assert rejected["loadcell1"].get("wrong_dlc") == 5, rejected
    assert rejected["bus.rx"].get("remote_frame") == 2, rejected
    assert rejected["bus.rx"].get("error_frame") == 1, rejected
    assert "unknown_id" not in rejected["bus.rx"], "the kernel filter let other IDs through"
    assert not rejected["loadcell2"].get("bad_crc"), rejected
