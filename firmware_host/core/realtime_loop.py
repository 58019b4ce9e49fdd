"""Real-time mode: optional OS real-time settings and the wall-clock loop around the executive."""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import stat
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import BinaryIO

from firmware_host.core.executive import CycleReport, Executive
from firmware_host.core.state_machine import State
from firmware_host.core.timing import Clock, CycleTiming, DeadlineSchedule

MCL_CURRENT = 1
MCL_FUTURE = 2
FIFO_PRIORITY = 80
PM_QOS_DEVICE = "/dev/cpu_dma_latency"


@dataclass
class RealtimeReport:
    """What was applied and what was refused (and why), one line each; and the open PM QoS
    request, which holds only while its file stays open (`release_realtime_settings`)."""

    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    latency_request: BinaryIO | None = field(default=None, repr=False)

    def lines(self) -> list[str]:
        return [f"applied: {a}" for a in self.applied] + [f"not applied: {r}"
                                                          for r in self.refused]


def apply_realtime_settings(cpu: int | None = None, priority: int = FIFO_PRIORITY,
                            lock_memory: bool = True,
                            pm_qos_device: str = PM_QOS_DEVICE) -> RealtimeReport:
    """SCHED_FIFO for the calling thread, mlockall, CPU affinity, a zero wake-up latency
    request, frozen GC; each reported. Undo with `release_realtime_settings`.

    None of them is required: a loop without them still runs, with worse lateness, and the
    report says which ones the OS refused (typically: not root, no CAP_SYS_NICE/IPC_LOCK, or
    a container's RT budget of zero).
    """
    report = RealtimeReport()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        report.applied.append(f"SCHED_FIFO priority {priority}")
    except (PermissionError, OSError, AttributeError) as err:
        report.refused.append(f"SCHED_FIFO ({err})")
    if lock_memory:
        _mlockall(report)
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            report.applied.append(f"CPU affinity {{{cpu}}}")
        except (OSError, ValueError) as err:
            report.refused.append(f"CPU affinity {cpu} ({err})")
    report.latency_request = request_zero_wakeup_latency(report, pm_qos_device)
    # Everything allocated so far (modules, config, the model) moves out of the GC's reach, and
    # the loop runs without collections: a full collection costs milliseconds.
    gc.collect()
    gc.freeze()
    gc.disable()
    report.applied.append("gc.freeze() and no collection in the loop")
    return report


def _mlockall(report: RealtimeReport) -> None:
    name = ctypes.util.find_library("c")
    if name is None:
        report.refused.append("mlockall (no libc found)")
        return
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        report.applied.append("mlockall(MCL_CURRENT | MCL_FUTURE)")
    else:
        report.refused.append(f"mlockall ({os.strerror(ctypes.get_errno())})")


def request_zero_wakeup_latency(report: RealtimeReport, device: str) -> BinaryIO | None:
    """Ask PM QoS for 0 µs CPU wake-up latency (as cyclictest does): idle CPUs poll instead of
    entering an idle state. On a VM a halted vCPU gives its core back to the host, and the
    loop wakes to cold caches: measured here, one inverse-statics update took 100 µs median
    after each sleep, 47 µs with this request, 33 µs back to back. The cost is a CPU that
    never idles. The request holds while the file is open. Only the kernel's character
    device counts: a missing node is refused, never created."""
    handle: BinaryIO | None = None
    try:
        handle = os.fdopen(os.open(device, os.O_WRONLY), "wb", buffering=0)
        if not stat.S_ISCHR(os.fstat(handle.fileno()).st_mode):
            raise OSError(f"{device} is not a character device")
        handle.write(struct.pack("=i", 0))
    except OSError as err:
        if handle is not None:
            handle.close()
        report.refused.append(f"PM QoS {device} = 0 µs ({err.strerror or err})")
        return None
    report.applied.append(f"PM QoS {device} = 0 µs (CPUs poll instead of idling)")
    return handle


def release_realtime_settings(report: RealtimeReport) -> None:
    """Drop the latency request and give collection back to the GC (scheduling class and
    affinity stay: they belong to the thread, which the caller may reset)."""
    if report.latency_request is not None:
        report.latency_request.close()
        report.latency_request = None
    gc.enable()
    gc.unfreeze()


def apply_helper_thread_settings(report: RealtimeReport, thread_id: int | None,
                                 cpu: int | None, priority: int = FIFO_PRIORITY - 1,
                                 name: str = "helper thread") -> None:
    """SCHED_FIFO `priority` (below the loop's) and the loop's CPU for a thread that shares
    the loop's GIL (the telemetry writer), reported in `report`.

    A SCHED_OTHER thread that holds the GIL when the OS preempts it for another process
    blocks the real-time loop for that process's whole time slice (milliseconds): measured
    at 1 kHz with --rt on a loaded machine, 226 missed deadlines per 10,000 with the writer
    left normal, 2 without telemetry and 2 with this. On the loop's CPU and below its
    priority, the thread runs only while the loop sleeps."""
    if thread_id is None:
        report.refused.append(f"{name}: not started")
        return
    try:
        if cpu is not None:
            os.sched_setaffinity(thread_id, {cpu})
        os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError, AttributeError) as err:
        report.refused.append(f"{name} SCHED_FIFO priority {priority} ({err})")
        return
    where = "" if cpu is None else f" on CPU {cpu}"
    report.applied.append(f"{name} SCHED_FIFO priority {priority}{where}")


def run_loop(executive: Executive, clock: Clock, period_s: float, *,
             duration_s: float | None = None, stop: threading.Event | None = None,
             on_cycle: Callable[[CycleReport], None] | None = None,
             before_cycle: Callable[[float], object] | None = None) -> CycleTiming:
    """Run the executive at a fixed rate on absolute deadlines until duration or stop.

    Each cycle gets the wall time at its start (for freshness), its lateness and the previous
    cycle's compute time (telemetry). Overruns are counted by the schedule; the executive
    sees the streak (its watchdog faults on a long one). `before_cycle(now)` runs first in each
    cycle, before the cycle's clock reading (a test's fake devices emit their frames there).
    """
    schedule = DeadlineSchedule(clock, period_s)
    start_s = schedule.deadline_s
    if executive.machine.state is State.STARTUP:
        executive.startup(start_s)
    compute_s = 0.0
    while not (stop is not None and stop.is_set()):
        # Before waiting: a wait for a deadline past the end would count a cycle never run.
        if (duration_s is not None
                and schedule.deadline_s + period_s - start_s > duration_s + 1e-9):
            break
        end_s = None if duration_s is None else start_s + duration_s + 1e-9
        deadline = schedule.wait_next(end_s)
        if end_s is not None and deadline > end_s:
            break  # an overrun skipped past the end (not counted as a cycle)
        lateness_s = clock.now() - deadline  # at wake-up, before any of the cycle's work
        if before_cycle is not None:
            before_cycle(clock.now())
        begin = clock.now()
        timing = schedule.timing
        started = time.perf_counter()  # the real cost, whatever the loop's clock does
        report = executive.cycle(begin, period_s, lateness_s, compute_s,
                                 overrun_streak=timing.overrun_streak,
                                 missed_deadlines=timing.missed_deadlines)
        compute_s = time.perf_counter() - started
        schedule.record_compute(compute_s)
        if on_cycle is not None:
            on_cycle(report)
    return schedule.timing
