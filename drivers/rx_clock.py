"""Reception time from the frames' own timestamps, on the loop's clock (one domain per bus).

A frame that waited in a backlog (a flood above the drain's `max_frames`, a late cycle) is as
old as its `msg.timestamp` says, not as the drain that reads it: judging freshness at drain
time made 200 ms old readings look fresh. Each bus stamps frames on its own clock (SocketCAN:
the kernel's receive time; python-can's virtual bus: `time.time()`; the lock-step hub: the
simulated time), so one `ReceptionClock` per bus maps them with an offset estimated from the
drains themselves: `now - timestamp` is the offset plus the frame's wait, so its minimum over
the drains is the offset (plus the shortest wait). A backlog only adds waits, so it never
moves the estimate; the estimate may rise by `DRIFT_S_PER_S` (clock drift between the two
clocks), and a clock step is re-anchored after `REANCHOR_AFTER_S` of every frame looking older
than `REANCHOR_GAP_S` (devices look stale meanwhile: a safe direction). A frame without a
timestamp (0) is taken as received now.
"""

from __future__ import annotations

import math

DRIFT_S_PER_S = 1e-3  # 1000 ppm between the bus's clock and ours
REANCHOR_GAP_S = 0.1
REANCHOR_AFTER_S = 0.5


class ReceptionClock:
    """Maps one bus's frame timestamps to the loop clock (module docstring)."""

    def __init__(self, *, enabled: bool = True) -> None:
        self.enabled = enabled  # False: every frame is received at the drain (no timestamps)
        self.offset_s: float | None = None  # loop time - bus time, estimated
        self._drain_s: float | None = None
        self._drain_min_s = math.inf  # the smallest now - timestamp of this drain
        self._old_since_s: float | None = None  # since when every drain looks too old
        self.reanchors = 0

    def start_drain(self, now: float) -> None:
        offset, last = self.offset_s, self._drain_s
        if offset is not None and last is not None:
            self.offset_s = offset + DRIFT_S_PER_S * max(now - last, 0.0)
        self._drain_s = now
        self._drain_min_s = math.inf

    def received_s(self, timestamp: float, now: float) -> float:
        """When (loop clock) a frame stamped `timestamp` (bus clock) arrived; at most `now`."""
        if not (timestamp > 0.0 and self.enabled):
            return now
        sample = now - timestamp
        self._drain_min_s = min(self._drain_min_s, sample)
        offset = self.offset_s
        if offset is None or sample < offset:
            self.offset_s = offset = sample
        received = timestamp + offset
        return received if received < now else now

    def end_drain(self, now: float) -> None:
        offset, sample = self.offset_s, self._drain_min_s
        if offset is None or sample == math.inf or sample - offset <= REANCHOR_GAP_S:
            self._old_since_s = None
            return
        if self._old_since_s is None:
            self._old_since_s = now
        elif now - self._old_since_s >= REANCHOR_AFTER_S:
            self.offset_s, self._old_since_s = sample, None
            self.reanchors += 1
