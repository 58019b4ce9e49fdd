"""Clocks and the absolute-deadline cycle schedule.

`next += period; sleep_until(next)` (ros2_control's sleeping policy): a relative sleep would
drift by the cycle's own compute time. An overrun skips the missed periods (counted) instead of
bursting to catch up. In CPython we sleep to ~200 us before the deadline and spin the rest:
the kernel's sleep granularity is coarse, and spinning a whole period would trip RT throttling.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

SPIN_MARGIN_S = 200e-6
SAMPLE_WINDOW = 1 << 18


class Clock(Protocol):
    """Monotonic seconds, and a way to wait for an absolute time."""

    def now(self) -> float: ...

    def sleep_until(self, deadline_s: float) -> None: ...


class RealClock:
    """`time.monotonic` with sleep-then-spin waiting."""

    def __init__(self, spin_margin_s: float = SPIN_MARGIN_S) -> None:
        self.spin_margin_s = spin_margin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        """Sleep to `spin_margin_s` before the deadline, then spin on `now()` (so a subclass
        with its own time base waits on it)."""
        remaining = deadline_s - self.now()
        if remaining > self.spin_margin_s:
            time.sleep(remaining - self.spin_margin_s)
        while self.now() < deadline_s:
            pass


@dataclass
class CycleTiming:
    """Per-cycle lateness and compute time, and missed-deadline accounting."""

    period_s: float
    cycles: int = 0
    missed_deadlines: int = 0   # periods skipped because a cycle overran
    overrun_streak: int = 0     # consecutive cycles that overran
    # The most recent samples only: a loop that runs for days must not grow without bound
    # (and with mlockall every byte stays resident). 2**18 cycles: over 4 min at 1 kHz.
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=SAMPLE_WINDOW))
    compute_s: deque[float] = field(default_factory=lambda: deque(maxlen=SAMPLE_WINDOW))

    def summary(self) -> dict[str, float]:
        """Medians, p99 and max in microseconds (NaN before the first cycle)."""
        return {
            **_stats_us("lateness", self.lateness_s),
            **_stats_us("compute", self.compute_s),
            "cycles": float(self.cycles),
            "missed_deadlines": float(self.missed_deadlines),
        }


def _stats_us(name: str, samples: Sequence[float]) -> dict[str, float]:
    if not samples:
        return {f"{name}_median_us": math.nan, f"{name}_p99_us": math.nan,
                f"{name}_max_us": math.nan}
    values = np.asarray(samples) * 1e6
    return {f"{name}_median_us": float(np.median(values)),
            f"{name}_p99_us": float(np.percentile(values, 99)),
            f"{name}_max_us": float(np.max(values))}


class DeadlineSchedule:
    """Absolute deadlines at a fixed period, with overrun detection and skipping."""

    def __init__(self, clock: Clock, period_s: float, start_s: float | None = None) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.clock = clock
        self.period_s = period_s
        self.deadline_s = clock.now() if start_s is None else start_s
        self.timing = CycleTiming(period_s)

    def wait_next(self, end_s: float | None = None) -> float:
        """Wait for the next deadline; return the cycle's nominal start time.

        If the previous cycle ran past this deadline, the periods it covered are counted as
        missed and skipped, so the loop keeps its phase instead of bursting. A deadline the
        skip put past `end_s` is returned at once, neither waited for nor counted as a cycle:
        the caller stops there, and `cycles` stays the number of cycles run.
        """
        self.deadline_s += self.period_s
        now = self.clock.now()
        if now > self.deadline_s:
            missed = int((now - self.deadline_s) // self.period_s) + 1
            self.timing.missed_deadlines += missed
            self.timing.overrun_streak += 1
            self.deadline_s += missed * self.period_s
        else:
            self.timing.overrun_streak = 0
        if end_s is not None and self.deadline_s > end_s:
            return self.deadline_s
        self.clock.sleep_until(self.deadline_s)
        self.timing.lateness_s.append(self.clock.now() - self.deadline_s)
        self.timing.cycles += 1
        return self.deadline_s

    def record_compute(self, seconds: float) -> None:
        self.timing.compute_s.append(seconds)
