"""Support for the closed-loop process tests: test-only configs, the two programs as children
(`wirearm run`, `wirearm sim`) with their logs, and a reader that watches the bus continuously.

Timing is relaxed for emulated guests (tools/run-in-vcan-vm under TCG runs Python 10-40x
slower): a 20 Hz loop, 1 s freshness windows, 2 s drive watchdogs, minutes-long device and
pretension timeouts. These tests check what the processes do, not how fast.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import can
import pytest
import yaml

from drivers.config import FrameIds, load_bus_config
from drivers.errors import FrameError
from drivers.wirearm_codec import (
    ControllerCommand,
    ControllerCommandKind,
    DriveFault,
    DriveState,
    DriveStatus,
    Heartbeat,
    decode_drive_status,
    decode_heartbeat,
    encode_controller_command,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from tests.vcan.processes import ProcessGroup

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"

#: Loop rate of the controller under test: low enough for two emulated CPUs shared with the plant.
LOOP_RATE_HZ = 20.0
#: Freshness windows (controller; bus.yaml allows at most 1 s) and command watchdog (plant
#: drives), seconds. The watchdog is 2 s, not 1: with the host loaded (load 4-5 on 2 cores) the
#: guest stalled the controller over a second in PRETENSION and in RUN (COMMAND_TIMEOUT). What
#: the tests assert is unchanged: no fault while both run, the fault once one is killed.
STALE_S = 1.0
WATCHDOG_S = 2.0
#: The plant's drive status and tension frames, each, per second: 2.5 per controller cycle and
#: 50 per freshness window. Every frame costs the plant a send and the controller a receive
#: and a decode, tens of times slower under TCG; at 200 Hz there were 800 a second, 40 per
#: cycle for a loop that uses one, on two guest CPUs that a loaded host already starves (CI:
#: the plant fell behind in pretension, tensions overshot to 6-7 N, FOLLOWING_ERROR).
FRAME_RATE_HZ = 50.0

#: Both programs import numpy and scipy (~10 s each under TCG), then wait for devices and
#: pretension: ~30 s to RUN in the VM, a second natively.
STARTUP_S = 240.0
#: A fault (stale devices, drive watchdog) is detected within a second or two, even under TCG.
FAULT_S = 60.0
#: A child asked to stop (SIGTERM) finishes its cycle, sends its last frames and prints.
EXIT_S = 60.0
POLL_S = 0.1

T = TypeVar("T")

CONTROL_OVERRIDES: dict[str, object] = {
    "loop_rate_hz": LOOP_RATE_HZ,
    "drive_enable_grace_s": STALE_S,
    "device_wait_timeout_s": 180.0,
    "pretension_timeout_s": 180.0,
    "pretension_tolerance_n": 0.3,
    "overrun_fault_streak": 100_000,
    # Gentle and robust against a plant that ticks at ~50 Hz instead of 1 kHz under TCG: the
    # tension loop only, slowly (the outer tip loop adds nothing to what these tests check).
    "tension_bandwidth_hz": 1.0,
    "tip_feedback_enabled": False,
    "tip_feedback_bandwidth_hz": 0.1,
    # 10 cycles are 0.5 s at 20 Hz, shorter than the freshness windows: a guest whose
    # plant process is starved that long (CI on a loaded 2-core host) froze the pulleys
    # under a still-integrating PI and faulted FOLLOWING_ERROR in RUN. These tests check
    # what the processes do with frames; a stuck pulley has its own lock-step tests.
    "following_error_limit_rad": 0.5,
}


@dataclass(frozen=True)
class LoopConfigs:
    bus: Path
    control: Path
    sim: Path

    def frame_ids(self) -> FrameIds:
        return FrameIds(load_bus_config(self.bus))


def write_loop_configs(folder: Path, channel: str) -> LoopConfigs:
    """Copies of configs/{bus,control,sim}.yaml with the relaxed timing above, in ``folder``."""
    bus = _load(CONFIGS / "bus.yaml")
    bus["bus"].update(interface="socketcan", channel=channel)
    bus["timing"].update(drive_stale_after_s=STALE_S, tension_stale_after_s=STALE_S)
    control = {**_load(CONFIGS / "control.yaml"), **CONTROL_OVERRIDES}
    sim = _load(CONFIGS / "sim.yaml")
    sim["truth_rate_hz"] = 0
    sim["drives"].update(watchdog_timeout_s=WATCHDOG_S, status_rate_hz=FRAME_RATE_HZ)
    sim["load_cells"].update(frame_rate_hz=FRAME_RATE_HZ)
    configs = LoopConfigs(folder / "bus.yaml", folder / "control.yaml", folder / "sim.yaml")
    for path, data in ((configs.bus, bus), (configs.control, control), (configs.sim, sim)):
        path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return configs


def exact_filters(frame_ids: Sequence[int]) -> list[can.typechecking.CanFilter]:
    """Kernel filters that pass exactly these standard IDs."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in frame_ids]


def _load(path: Path) -> dict[str, Any]:
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(data, dict), path
    return data


@dataclass
class Child:
    """A started program, its stderr log and what it is called in failure messages."""

    name: str
    proc: subprocess.Popen[str]
    log: Path

    def running(self) -> bool:
        return self.proc.poll() is None

    def describe(self, lines: int = 15) -> str:
        status = "running" if self.running() else f"exited {self.proc.returncode}"
        text = self.log.read_text(encoding="utf-8", errors="replace") if self.log.exists() else ""
        tail = [line for line in text.replace("\r", "\n").splitlines() if line.strip()][-lines:]
        return f"--- {self.name} (pid {self.proc.pid}, {status}), stderr tail:\n" + "\n".join(tail)


def wirearm(
    processes: ProcessGroup, name: str, args: Sequence[str], log_dir: Path
) -> Child:
    """Start ``wirearm ARGS...`` with this interpreter; stderr goes to ``log_dir/NAME.log``."""
    log = log_dir / f"{name}.log"
    argv = [sys.executable, "-m", "firmware_host.cli", *args]
    return Child(name, processes.start(argv, stderr_path=log), log)


def start_plant(
    processes: ProcessGroup, configs: LoopConfigs, channel: str, log_dir: Path
) -> Child:
    return wirearm(processes, "plant", [
        "sim", "--bus", "socketcan", "--channel", channel, "--bus-config", str(configs.bus),
        "--sim-config", str(configs.sim), "--status-interval", "5",
    ], log_dir)


def start_controller(
    processes: ProcessGroup, configs: LoopConfigs, channel: str, log_dir: Path
) -> Child:
    return wirearm(processes, "controller", [
        "run", "--bus", "socketcan", "--channel", channel, "--bus-config", str(configs.bus),
        "--control-config", str(configs.control), "--log", str(log_dir / "telemetry.csv"),
        "--json",
    ], log_dir)


@dataclass(frozen=True)
class Beat:
    """One decoded controller heartbeat and when (monotonic s) the watcher read it."""

    at_s: float
    state: State
    fault: FaultReason
    cycle: int


class BusWatch:
    """Reads the controller's heartbeats (and, when asked, drive status frames) in a thread,
    all the time: an unread SocketCAN socket silently drops what it cannot hold.

    Status frames are kept raw, latest per ID, and decoded on demand (decoding hundreds of
    frames a second in Python would take CPU the emulated plant needs).
    """

    def __init__(self, bus: can.BusABC, heartbeat_id: int) -> None:
        self._bus = bus
        self._heartbeat_id = heartbeat_id
        self._lock = threading.Lock()
        self._beats: list[Beat] = []
        self._latest: dict[int, tuple[float, can.Message]] = {}
        self.undecodable = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vcan-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=POLL_S)
            if msg is None or msg.is_error_frame:
                continue
            now = time.monotonic()
            if msg.arbitration_id != self._heartbeat_id:
                with self._lock:
                    self._latest[msg.arbitration_id] = (now, msg)
                continue
            try:
                beat = decode_heartbeat(msg)
            except FrameError:
                self.undecodable += 1
                continue
            with self._lock:
                self._beats.append(_beat(now, beat))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10 * POLL_S + 5.0)

    def beats(self, since_s: float = 0.0) -> list[Beat]:
        with self._lock:
            return [b for b in self._beats if b.at_s >= since_s]

    def last_beat(self, since_s: float = 0.0) -> Beat | None:
        with self._lock:
            beat = self._beats[-1] if self._beats else None
        return beat if beat is not None and beat.at_s >= since_s else None

    def status(self, frame_id: int, since_s: float = 0.0) -> DriveStatus | None:
        """The latest status frame on ``frame_id`` read at or after ``since_s``, decoded."""
        with self._lock:
            entry = self._latest.get(frame_id)
        if entry is None or entry[0] < since_s:
            return None
        return decode_drive_status(entry[1])

    def last_seen_s(self, frame_id: int) -> float | None:
        """When (monotonic s) a frame on ``frame_id`` was last read, or None if never."""
        with self._lock:
            entry = self._latest.get(frame_id)
        return None if entry is None else entry[0]

    def describe(self) -> str:
        """The last heartbeat and every watched status frame's latest value, for failures."""
        with self._lock:
            latest = sorted(self._latest.items())
        lines = [f"last heartbeat: {self.last_beat()}"]
        now = time.monotonic()
        for frame_id, (at_s, msg) in latest:
            try:
                value: object = decode_drive_status(msg)
            except FrameError as err:
                value = err
            lines.append(f"0x{frame_id:03x} ({now - at_s:.1f} s ago): {value}")
        return "\n".join(lines)


def _beat(now: float, beat: Heartbeat) -> Beat:
    return Beat(now, State(beat.state), FaultReason(beat.fault_code), beat.cycle_counter)


def wait_for(
    what: str,
    probe: Callable[[], T | None],
    timeout_s: float,
    children: Sequence[Child],
    watch: BusWatch | None = None,
    must_run: Sequence[Child] = (),
) -> T:
    """Poll ``probe`` until it returns a value; fail (with the children's logs) at the deadline
    or as soon as a child in ``must_run`` has exited."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value is not None:
            return value
        dead = [c.name for c in must_run if not c.running()]
        if dead or time.monotonic() > deadline:
            why = f"{', '.join(dead)} exited" if dead else f"not within {timeout_s:g} s"
            seen = watch.describe() if watch is not None else ""
            pytest.fail(
                f"waiting for {what}: {why}\n{seen}\n"
                + "\n".join(c.describe() for c in children),
                pytrace=False,
            )
        time.sleep(POLL_S)


#: Controller cycles to run before the plant starts (see `start_loop`).
WARM_CYCLES = 10
#: How often `start_loop` resets the known spurious start-up DRIVE_FAULT (see there).
MAX_SPURIOUS_RESETS = 2
#: How often `start_loop` starts both programs afresh after a start-up fault that a starved
#: guest explains (see there).
START_ATTEMPTS = 2
#: What a plant starved of CPU during start-up shows as (its frames late, its pulleys and
#: tensions behind their commands): faults of the start-up, not of what the tests check (see
#: also `_starved`: drives whose command watchdog tripped).
STARVED_REASONS = (FaultReason.DRIVE_STALE, FaultReason.LOADCELL_STALE,
                   FaultReason.FOLLOWING_ERROR, FaultReason.TENSION_TRACKING,
                   FaultReason.OVER_TENSION, FaultReason.SLACK_WIRE)


@dataclass
class Loop:
    """The controller and the plant, both running, the controller in RUN."""

    controller: Child
    plant: Child
    watch: BusWatch
    ids: FrameIds
    resets: list[float]  # when start_loop reset a spurious start-up DRIVE_FAULT
    started_s: float  # when (monotonic s) the start-up that reached RUN began

    @property
    def children(self) -> tuple[Child, Child]:
        return self.controller, self.plant

    @property
    def clean_since_s(self) -> float:
        """Since when the heartbeats are this start-up's, after its last RESET if any."""
        return self.resets[-1] if self.resets else self.started_s

    def drive_statuses(self, since_s: float = 0.0) -> list[DriveStatus] | None:
        """Both drives' latest status read after ``since_s``, or None until both have one."""
        statuses = [self.watch.status(i, since_s) for i in self.ids.drive_status]
        return None if any(s is None for s in statuses) else [s for s in statuses if s is not None]


class _StartFaultedError(Exception):
    """The start-up faulted for a reason in STARVED_REASONS; the message says what was seen."""


def start_loop(
    processes: ProcessGroup,
    configs: LoopConfigs,
    watch: BusWatch,
    command_bus: can.BusABC,
    channel: str,
    log_dir: Path,
) -> Loop:
    """Start the controller, then (once it cycles) the plant; wait until the controller is in
    RUN (`_start_once`). A start-up fault that a plant starved of CPU explains (STARVED_REASONS:
    a loaded host stalls the whole TCG guest) stops both programs and starts them afresh, at
    most START_ATTEMPTS times in all, with a warning; any other fault fails at once. What the
    tests check begins in RUN, on the start-up that reached it (`Loop.clean_since_s`)."""
    for attempt in range(1, START_ATTEMPTS + 1):
        try:
            return _start_once(processes, configs, watch, command_bus, channel, log_dir)
        except _StartFaultedError as fault:
            if attempt == START_ATTEMPTS:
                pytest.fail(f"{fault} (start-up attempt {attempt} of {START_ATTEMPTS})",
                            pytrace=False)
            warnings.warn(f"start-up attempt {attempt} faulted, starting both programs "
                          f"again: {str(fault).splitlines()[0]}", stacklevel=1)
    raise AssertionError("unreachable")


def _stop_children(children: Sequence[Child]) -> None:
    for child in children:
        ProcessGroup.kill(child.proc, signal.SIGTERM)
    for child in children:
        try:
            child.proc.communicate(timeout=EXIT_S)
        except subprocess.TimeoutExpired:
            ProcessGroup.kill(child.proc)
            child.proc.communicate()


def _start_once(
    processes: ProcessGroup,
    configs: LoopConfigs,
    watch: BusWatch,
    command_bus: can.BusABC,
    channel: str,
    log_dir: Path,
) -> Loop:
    """One start-up: controller, then plant, to RUN. Any fault on the way fails at once, except
    the known spurious one below (RESET) and those of STARVED_REASONS (`_StartFaultedError`).

    The plant starts second because the executive's enable grace (`ENABLE_GRACE_S`, 0.1 s of
    the PRETENSION state) is counted from the cycle that enters PRETENSION, while the enable
    command only goes out at the end of that cycle: when that cycle is slow (the process's
    first, under emulation ~0.2 s), the next cycle is already past the grace and calls the
    still-DISABLED drives a DRIVE_FAULT. Started second, the plant makes the controller enter
    PRETENSION on a warm cycle. Should the fault still happen (DRIVE_FAULT out of PRETENSION
    while both drives report no fault of their own), the operator's RESET is sent, at most
    MAX_SPURIOUS_RESETS times, with a warning: that is the product bug, not this tier's subject.
    The grace now counts from the first enable command, but the order stays: started together
    (measured under host load), the controller's first cycles, slow beside the plant's import,
    left the enabled drives without a command for over their 1 s watchdog (then) (COMMAND_TIMEOUT).
    """
    ids = configs.frame_ids()
    started = time.monotonic()
    controller = start_controller(processes, configs, channel, log_dir)

    def cycling() -> Beat | None:
        beat = watch.last_beat(started)
        return beat if beat is not None and beat.cycle >= WARM_CYCLES else None

    wait_for("the controller's heartbeat", cycling, STARTUP_S, [controller], watch,
             must_run=[controller])
    plant = start_plant(processes, configs, channel, log_dir)
    loop = Loop(controller, plant, watch, ids, [], started)

    def in_run() -> Beat | None:
        beat = watch.last_beat(started)
        if beat is None:
            return None
        since_reset = watch.beats(loop.resets[-1]) if loop.resets else [beat]
        if all(b.state is State.FAULT for b in since_reset) and loop.resets:
            return None  # the RESET is on its way
        if beat.state in (State.FAULT, State.ESTOP):
            if not _spurious_enable_fault(loop, beat):
                seen = (f"controller went to {beat.state.name} ({beat.fault.name}) before RUN"
                        f"\n{watch.describe()}\n"
                        + "\n".join(c.describe() for c in loop.children))
                if beat.state is State.FAULT and _starved(loop, beat):
                    _stop_children(loop.children)
                    raise _StartFaultedError(seen)
                pytest.fail(seen, pytrace=False)
            warnings.warn(f"controller: spurious start-up DRIVE_FAULT (ENABLE_GRACE_S); "
                          f"RESET {len(loop.resets) + 1}", stacklevel=1)
            counter = len(loop.resets) + 1
            command_bus.send(encode_controller_command(
                ids.command, ControllerCommand(ControllerCommandKind.RESET, counter)))
            loop.resets.append(time.monotonic())
            return None
        return beat if beat.state is State.RUN else None

    wait_for("the controller to reach RUN", in_run, STARTUP_S, loop.children, watch,
             must_run=loop.children)
    print(f"controller in RUN {time.monotonic() - started:.1f} s after start"
          + (f" ({len(loop.resets)} RESET)" if loop.resets else ""))
    return loop


def _starved(loop: Loop, beat: Beat) -> bool:
    """A start-up fault a starved guest explains: one of STARVED_REASONS, or a DRIVE_FAULT of
    drives that say why: their command watchdog (no command for `WATCHDOG_S` while enabled)."""
    if beat.fault in STARVED_REASONS:
        return True
    statuses = loop.drive_statuses(loop.started_s)
    return (beat.fault is FaultReason.DRIVE_FAULT and statuses is not None
            and any(s.faults & DriveFault.COMMAND_TIMEOUT for s in statuses))


def _spurious_enable_fault(loop: Loop, beat: Beat) -> bool:
    if beat.fault is not FaultReason.DRIVE_FAULT or len(loop.resets) >= MAX_SPURIOUS_RESETS:
        return False
    before = [b.state for b in loop.watch.beats(loop.started_s) if b.state is not State.FAULT]
    statuses = loop.drive_statuses(loop.started_s)
    return (bool(before) and before[-1] is State.PRETENSION and statuses is not None
            and all(s.state is not DriveState.FAULT and s.faults is DriveFault.NONE
                    for s in statuses))
