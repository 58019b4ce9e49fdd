"""Sending a jog schedule on time, and watching the controller's heartbeat meanwhile.

The clock and the sleep are injected (defaults `time.monotonic`, `time.sleep`), so tests and a
lock-step demo run the same sender on a simulated clock with no real waiting.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from drivers.bus import BusWriter
from drivers.errors import FrameError
from drivers.wirearm_codec import Heartbeat, HeartbeatState, decode_heartbeat


class HeartbeatWatch:
    """The newest valid Heartbeat from the controller and when (caller's clock) it came."""

    def __init__(self, heartbeat_id: int) -> None:
        self.heartbeat_id = heartbeat_id
        self.latest: Heartbeat | None = None
        self.received_s: float | None = None
        self.count = 0

    def handle(self, msg: can.Message, now: float) -> bool:
        if msg.arbitration_id != self.heartbeat_id or msg.is_error_frame:
            return False
        try:
            self.latest = decode_heartbeat(msg)
        except FrameError:
            return False  # a monitor-side tool: a bad frame is just not shown
        self.received_s = now
        self.count += 1
        return True

    def state_name(self) -> str:
        if self.latest is None:
            return "none"
        try:
            return HeartbeatState(self.latest.state).name
        except ValueError:
            return str(self.latest.state)

    def age_s(self, now: float) -> float | None:
        return None if self.received_s is None else now - self.received_s


def drain(bus: can.BusABC, watch: HeartbeatWatch, now: float, max_frames: int = 64) -> int:
    """Hand every pending frame (at most `max_frames`) to `watch` without blocking."""
    seen = 0
    while seen < max_frames:
        msg = bus.recv(timeout=0.0)
        if msg is None:
            break
        watch.handle(msg, now)
        seen += 1
    return seen


@dataclass(frozen=True)
class SendReport:
    frames_scheduled: int
    frames_sent: int  # the rest failed to send (counted by reason in `ScheduleSender.writer`)
    duration_s: float
    max_lateness_s: float  # worst (actual - scheduled) send time


class ScheduleSender:
    """Sends `(time_s, frame)` pairs at `start + time_s`, on absolute deadlines.

    Frames with the same time go out together (one `BusWriter.send_all`). A plain sleep to the
    deadline is enough here: 50 Hz with a millisecond of jitter is far inside the controller's
    80 ms jog staleness, so no spinning. A late tick is sent at once (never skipped: every
    frame's counter is already assigned) and its lateness is reported.
    """

    def __init__(self, bus: can.BusABC, *, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, send_timeout_s: float = 0.0,
                 heartbeat: HeartbeatWatch | None = None) -> None:
        self.bus = bus
        self.clock = clock
        self.sleep = sleep
        self.writer = BusWriter(bus, send_timeout_s=send_timeout_s)
        self.heartbeat = heartbeat

    def run(self, schedule: Iterable[tuple[float, can.Message]],
            on_tick: Callable[[float], None] | None = None) -> SendReport:
        """Send the whole schedule; `on_tick(elapsed_s)` after each group (status display)."""
        start = self.clock()
        scheduled = sent = 0
        max_lateness_s = 0.0
        last_t = 0.0
        for t, group in itertools.groupby(schedule, key=lambda pair: pair[0]):
            frames = [msg for _, msg in group]
            now = self._wait_until(start + t)
            max_lateness_s = max(max_lateness_s, now - (start + t))
            sent += self.writer.send_all(frames, now)
            scheduled += len(frames)
            last_t = t
            if self.heartbeat is not None:
                drain(self.bus, self.heartbeat, now)
            if on_tick is not None:
                on_tick(now - start)
        return SendReport(scheduled, sent, last_t, max_lateness_s)

    def _wait_until(self, deadline: float) -> float:
        now = self.clock()
        if now < deadline:
            self.sleep(deadline - now)
            now = self.clock()
        return now
