"""The controller and the plant as separate processes on vcan0, one run shared by the two tests
that leave the loop running until a clean stop (each start-up of the two programs costs most
of a minute in an emulated guest): RUN held with the drives enabled, bad frames from a third
process rejected and counted, then SIGTERM: the controller disables the drives and exits with
its summary. The run's phases (`SharedRun`) run once each, in order; each test asserts on
its own. Its own module, so its programs are gone before the tests that kill one start theirs.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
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
    FAULT_S,
    STARTUP_S,
    WATCHDOG_S,
    Beat,
    BusWatch,
    Loop,
    exact_filters,
    start_loop,
    wait_for,
    write_loop_configs,
)
from tests.vcan.conftest import REPO, require_vcan0
from tests.vcan.helpers import recv_all
from tests.vcan.processes import ProcessGroup
from tests.vcan.test_vcan_closed_loop import HOLD_S, ORDER, stop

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
        quiet = loop.drive_statuses(time.monotonic() - 0.5)
        self._processes.stop_all()  # the run ends here: the plant too
        return Stopped(summary, quiet)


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
