"""The real-time demo as two processes: the plant in a forked child, the controller here.

The controller's thread does only what `wirearm run` does: `run_loop` around the `Executive`
on absolute deadlines, with the same overrun accounting and the same OVERRUN_STREAK fault. The
plant runs `sim.realtime.run_realtime` in its own process on its own 1 ms grid (a late tick
takes a longer quasi-static step rather than a burst), sends the pendant's scripted frames, and
publishes its truth into shared memory for the demo's summary and status line (never to the
controller: the executive only hears frames).

The controller talks on python-can's embedded `virtual` bus, opened by the one bus factory as
for `wirearm run --bus virtual`. That bus is in-process only, so a bridge (two threads of this
process, each blocked in a receive until a frame comes) forwards frames between its channel
and an `IpcBus` socket pair to the plant process, like a USB-CAN adapter between a host and a
bus. Frames cross it in tens of microseconds, well inside a bus's own latency.

Start-up happens before the first deadline: the child builds its plant and the parent its
executive (first solves included), both report ready, then both start on one shared clock
whose zero lies a little in the future, so neither begins late nor has to catch up.

The shared clock (`WorldClock`) is the one clock domain of the simulated world. When the whole
machine stops both processes (this VM's hypervisor does, for 50-200 ms now and then), no
reading of either process moves it for longer than `max_gap_s`; such a gap is frozen out for
both, so the simulated world does not see time pass while nothing ran, and every frozen stall
is counted and reported. A process starved on its own (the plant behind a busy CPU) is not a
stall: the other keeps reading the clock, and the lateness is real and reported as such.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import multiprocessing
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import can
import numpy as np

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from drivers import BusConfig
from drivers.bus import open_bus
from drivers.config import FrameIds, InterfaceConfig
from firmware_host.apps.foxglove.remote_jog import RemoteJog
from firmware_host.apps.truth_telemetry import TruthJoin
from firmware_host.core.executive import CycleReport, Executive
from firmware_host.core.realtime_loop import (
    apply_helper_thread_settings,
    apply_realtime_settings,
    release_realtime_settings,
    run_loop,
)
from firmware_host.core.telemetry import TelemetrySink, TelemetryWriter
from firmware_host.core.timing import SPIN_MARGIN_S, CycleTiming, RealClock
from sim.config import SimConfig
from sim.faults import FaultSpec
from sim.ipc_bus import IpcBus
from sim.plant import Plant
from sim.realtime import run_realtime

START_DELAY_S = 0.1       # the shared clock's zero, this far after both sides are ready
READY_TIMEOUT_S = 60.0    # a plant that cannot build itself by then is an error
RESULT_TIMEOUT_S = 10.0
PLANT_PRIORITY = 70       # with --rt: below the controller's SCHED_FIFO 80
BRIDGE_POLL_S = 0.05      # how often a bridge thread looks at its stop flag
_channel_numbers = itertools.count()
_ORIGIN, _LAST, _FROZEN, _STALLS, _LONGEST = range(5)
_TIME, _TIP = range(2)


class WorldClock(RealClock):
    """One monotonic clock for both processes (zero at `start_at`), frozen during stalls of
    the whole machine. Create it before forking; both sides then share it (`Clock` protocol).
    """

    def __init__(self, max_gap_s: float, spin_margin_s: float = SPIN_MARGIN_S) -> None:
        super().__init__(spin_margin_s)
        context = multiprocessing.get_context("fork")
        self._shared = context.RawArray("d", 5)
        self._lock = context.Lock()
        self.max_gap_s = max_gap_s
        self._shared[_ORIGIN] = self._shared[_LAST] = time.monotonic()

    def start_at(self, origin_monotonic_s: float) -> None:
        with self._lock:
            # Waiting for the zero is no stall: gaps count from the zero on.
            self._shared[_ORIGIN] = self._shared[_LAST] = origin_monotonic_s

    def now(self) -> float:
        shared = self._shared
        with self._lock:
            wall = time.monotonic()
            gap = wall - shared[_LAST]
            if gap > self.max_gap_s:
                # Nobody read the clock for this long: the whole machine was stopped.
                shared[_FROZEN] += gap
                shared[_STALLS] += 1.0
                shared[_LONGEST] = max(shared[_LONGEST], gap)
            shared[_LAST] = max(shared[_LAST], wall)
            world_s: float = wall - shared[_ORIGIN] - shared[_FROZEN]
            return world_s

    @property
    def stalls(self) -> tuple[int, float, float]:
        """Frozen stalls: count, total s, longest s."""
        return (int(self._shared[_STALLS]), self._shared[_FROZEN], self._shared[_LONGEST])


@dataclass
class PlantReport:
    """What the plant process measured of itself (see `sim.realtime.RunStats`)."""

    ticks: int = 0
    missed_ticks: int = 0
    overruns: int = 0
    send_errors: int = 0
    tick_median_us: float = math.nan
    tick_p99_us: float = math.nan
    realtime: list[str] = field(default_factory=list)
    error: str = ""


@dataclass(frozen=True)
class PlantJob:
    """Everything the child needs, inherited across the fork."""

    sim_config: SimConfig
    bus_config: BusConfig
    faults: tuple[FaultSpec, ...] | None
    operator_frames: Sequence[tuple[float, can.Message]]
    realtime_cpu: int | None
    realtime_settings: bool


class Bridge:
    """Frames both ways between a local bus and a link to another process, one thread each
    way; `close()` stops both and shuts neither bus (their owner does)."""

    def __init__(self, local: can.BusABC, link: can.BusABC) -> None:
        self._stop = threading.Event()
        self.forwarded = [0, 0]  # to the link, to the local bus
        self.dropped = 0         # the link's queue was full: the frame is lost, as on a bus
        self._threads = [threading.Thread(target=self._forward, args=(source, sink, index),
                                          daemon=True, name=f"wirearm-bridge-{index}")
                         for index, (source, sink) in enumerate(((local, link), (link, local)))]
        for thread in self._threads:
            thread.start()

    def _forward(self, source: can.BusABC, sink: can.BusABC, index: int) -> None:
        while not self._stop.is_set():
            try:
                msg = source.recv(timeout=BRIDGE_POLL_S)
            except can.CanError:
                return  # the link closed under us: nothing more will come
            if msg is None:
                continue
            try:
                sink.send(msg, timeout=0.0)
                self.forwarded[index] += 1
            except can.CanError:
                self.dropped += 1

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0 * BRIDGE_POLL_S + 1.0)


class TwoProcessDemo:
    """The plant process and its plumbing; `run(...)` runs the controller here."""

    def __init__(self, job: PlantJob, period_s: float) -> None:
        self.job = job
        self.clock = WorldClock(max_gap_s=10.0 * period_s)
        context = multiprocessing.get_context("fork")
        self.truth = context.RawArray("d", 2)
        self.truth[_TIME] = self.truth[_TIP] = math.nan
        self._go = context.Event()
        self._stop = context.Event()
        self._from_child, child_end = context.Pipe(duplex=False)
        self._link, plant_bus = IpcBus.pair(channel="demo")
        self._child = context.Process(target=self._plant_main, daemon=True,
                                      args=(plant_bus, child_end), name="wirearm-demo-plant")
        self._child.start()
        plant_bus.shutdown()  # the child's end, as this process inherited it
        child_end.close()
        self.plant = PlantReport()
        # After the fork: the child gets neither the virtual channel nor the bridge's threads.
        virtual = InterfaceConfig(interface="virtual",
                                  channel=f"wirearm-demo-{next(_channel_numbers)}")
        self.controller_bus = open_bus(virtual, FrameIds(job.bus_config).controller_receive_ids())
        self._bridge_bus = open_bus(virtual)
        self._bridge = Bridge(self._bridge_bus, self._link)

    def truth_tip_angle_rad(self) -> float:
        return float(self.truth[_TIP])

    # -- the child ------------------------------------------------------------------------
    def _plant_main(self, bus: IpcBus, result: Connection) -> None:
        self._link.shutdown()  # the parent's end, as the child inherited it
        report = PlantReport()
        try:
            report = self._serve(bus, result)
        except Exception as err:  # a plant that dies must say why, not leave the parent hanging
            report.error = f"{type(err).__name__}: {err}"
        finally:
            result.send(report)
            result.close()
            bus.shutdown()

    def _serve(self, bus: IpcBus, result: Connection) -> PlantReport:
        job, report = self.job, PlantReport()
        plant = Plant(job.sim_config, job.bus_config, faults=job.faults)
        frames = sorted(job.operator_frames, key=lambda item: item[0])
        result.send("ready")
        if not self._go.wait(READY_TIMEOUT_S):
            raise TimeoutError("the controller never started the clock")
        realtime = None
        if job.realtime_settings:
            other_cpu = None if job.realtime_cpu is None else 1 - job.realtime_cpu % 2
            realtime = apply_realtime_settings(cpu=other_cpu, priority=PLANT_PRIORITY)
            report.realtime = realtime.lines()
        next_frame = 0

        def on_tick(plant: Plant) -> None:
            nonlocal next_frame
            self.truth[_TIME] = plant.time_s
            self.truth[_TIP] = plant.truth().tip.angle_rad
            while next_frame < len(frames) and frames[next_frame][0] <= plant.time_s:
                with contextlib.suppress(can.CanError):  # a full link drops it, as a queue
                    bus.send(frames[next_frame][1], timeout=0.0)
                next_frame += 1

        self.clock.sleep_until(0.0)
        try:
            stop: Any = self._stop  # a process-shared Event: is_set() as threading's
            stats = run_realtime(plant, bus, stop=stop, clock=self.clock.now,
                                 on_tick=on_tick)
        finally:
            if realtime is not None:
                release_realtime_settings(realtime)
        report.ticks, report.missed_ticks = stats.ticks, stats.missed_ticks
        report.overruns, report.send_errors = stats.overruns, stats.send_errors
        if stats.busy_s:
            busy = np.asarray(stats.busy_s) * 1e6
            report.tick_median_us = float(np.median(busy))
            report.tick_p99_us = float(np.percentile(busy, 99))
        return report

    # -- the parent -----------------------------------------------------------------------
    def run(self, arm: ArmConfig, control: ControlConfig, duration_s: float,
            telemetry: TelemetrySink | None, on_cycle: Callable[[CycleReport], None],
            realtime_settings: bool, realtime_cpu: int | None,
            remote_jog: RemoteJog | None = None) -> CycleTiming:
        """Build the executive, start both on the shared clock, run, shut down."""
        # The plant's truth joins the telemetry rows here: the executive never sees it.
        joined = None if telemetry is None else TruthJoin(telemetry, self.truth_tip_angle_rad)
        executive = Executive(self.controller_bus, arm, control, self.job.bus_config,
                              telemetry=joined, remote_jog=remote_jog)
        self._wait_ready()
        realtime = apply_realtime_settings(cpu=realtime_cpu) if realtime_settings else None
        if realtime is not None and isinstance(telemetry, TelemetryWriter):
            # The writer shares the loop's GIL (see `apply_helper_thread_settings`).
            apply_helper_thread_settings(realtime, telemetry.thread_id, realtime_cpu,
                                         name="telemetry thread")
        self.realtime_lines = realtime.lines() if realtime is not None else []
        self.clock.start_at(time.monotonic() + START_DELAY_S)
        self._go.set()
        self.clock.sleep_until(0.0)
        try:
            return run_loop(executive, self.clock, control.period_s, duration_s=duration_s,
                            on_cycle=on_cycle)
        finally:
            if realtime is not None:
                release_realtime_settings(realtime)
            executive.shutdown(self.clock.now())

    def _wait_ready(self) -> None:
        if not self._from_child.poll(READY_TIMEOUT_S):
            raise RuntimeError(f"the plant process was not ready after {READY_TIMEOUT_S:g} s")
        message: Any = self._from_child.recv()
        if message != "ready":
            error = message.error if isinstance(message, PlantReport) else repr(message)
            raise RuntimeError(f"the plant process failed to start: {error}")

    def close(self) -> None:
        """Stop the plant, collect its report, reap it, close the link (idempotent)."""
        self._stop.set()
        self._go.set()  # a child still waiting to start must not wait out its timeout
        if self._from_child.poll(RESULT_TIMEOUT_S):
            try:
                message = self._from_child.recv()
                if isinstance(message, PlantReport):
                    self.plant = message
            except EOFError:
                self.plant.error = "the plant process ended without a report"
        self._child.join(RESULT_TIMEOUT_S)
        if self._child.is_alive():
            self._child.kill()
            self._child.join()
        self._from_child.close()
        self._bridge.close()
        self.controller_bus.shutdown()
        self._bridge_bus.shutdown()
        self._link.shutdown()

    def __enter__(self) -> TwoProcessDemo:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
