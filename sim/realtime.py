"""Real-time runner: the plant in its own process against the wall clock, on a real bus.

Absolute deadlines (next += period) on `time.monotonic`; between deadlines the runner waits
in `bus.recv(timeout=...)`, so commands are handled as they arrive, stamped with their arrival
time. Overruns are counted and the missed ticks skipped rather than run in a burst.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from sim.plant import Plant


@dataclass
class RunStats:
    ticks: int = 0
    overruns: int = 0  # ticks whose deadline had passed before the previous one finished
    missed_ticks: int = 0
    frames_in: int = 0
    frames_out: int = 0
    send_errors: int = 0
    # Each tick's own cost (step, frames out, send), s: the most recent ticks only.
    busy_s: deque[float] = field(default_factory=lambda: deque(maxlen=1 << 18))


def run_realtime(plant: Plant, bus: can.BusABC, *, duration_s: float | None = None,
                 stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_tick: Callable[[Plant], None] | None = None) -> RunStats:
    """Run until `duration_s` (plant time) passes or `stop` is set. Plant time 0 = start."""
    stats = RunStats()
    period_s = plant.config.step_period_s
    origin_s = clock() - plant.time_s
    next_s = plant.time_s + period_s
    end_s = math.inf if duration_s is None else plant.time_s + duration_s
    while next_s <= end_s + 1e-9 and not (stop is not None and stop.is_set()):
        stats.frames_in += _receive_until(plant, bus, origin_s + next_s, clock, origin_s)
        started = time.perf_counter()
        plant.step(next_s)
        for frame in plant.outgoing(next_s):
            try:
                bus.send(frame, timeout=0.0)
                stats.frames_out += 1
            except can.CanError:
                stats.send_errors += 1  # a full queue: the frame is lost, as on hardware
        stats.busy_s.append(time.perf_counter() - started)
        stats.ticks += 1
        next_s += period_s
        late_s = clock() - origin_s - next_s
        if late_s > 0.0:
            skipped = math.floor(late_s / period_s) + 1
            stats.overruns += 1
            stats.missed_ticks += skipped
            next_s += skipped * period_s
        if on_tick is not None:
            on_tick(plant)
    return stats


def _receive_until(plant: Plant, bus: can.BusABC, deadline_s: float,
                   clock: Callable[[], float], origin_s: float) -> int:
    received = 0
    while (remaining := deadline_s - clock()) > 0.0:
        msg = bus.recv(timeout=remaining)
        if msg is None:
            break
        plant.handle(msg, clock() - origin_s)
        received += 1
    while (msg := bus.recv(timeout=0.0)) is not None:  # whatever arrived at the deadline
        plant.handle(msg, clock() - origin_s)
        received += 1
    return received
