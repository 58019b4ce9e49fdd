"""What every receiving driver shares: decode, counter check, plausibility, freshness, counts.

A frame is used only if it decodes (DLC, CRC), its values are plausible and its rolling counter
advanced by 1..max_step. Everything else is counted by reason and logged rate-limited; the
caller never sees it.

Re-synchronisation (AUTOSAR E2E profile 1: a repeated counter is never new data) follows what the
sender did, not whether our data is fresh: while frames keep reaching the counter check, the
counter is kept, so a sender that only repeats one frame (a hung sensor, a gateway replaying its
last buffer) stays rejected and goes stale, and only an advance brings it back. The counter is
forgotten only after `stale_after_s` without any such frame (a rebooted sender starts from any
value): the next frame is then accepted at once, which one-shot events (targets, commands) need.
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Callable
from typing import Generic, TypeVar

import can

from drivers.codec import COUNTER_MODULO
from drivers.errors import FrameError
from drivers.health import HealthState, RejectionCounter, RejectReason, freshness

V = TypeVar("V")

log = logging.getLogger("drivers")

# The rolling counter of a decoded frame value (its `counter` field), for `FrameSupervisor`:
# a C-level getter instead of a lambda called for every frame.
COUNTER_OF: Callable[[object], int] = operator.attrgetter("counter")


class CounterCheck:
    """Rolling 4-bit counter supervision (AUTOSAR E2E style): repeat and jump detection."""

    def __init__(self, max_step: int) -> None:
        if not 1 <= max_step < COUNTER_MODULO - 1:
            raise ValueError(f"max_step must be in 1..{COUNTER_MODULO - 2}, got {max_step}")
        self.max_step = max_step
        self.last: int | None = None
        self.lost_frames = 0  # frames skipped by accepted advances of more than 1

    def check(self, counter: int) -> RejectReason | None:
        """None if `counter` is acceptable (and remembered), else the reason."""
        if self.last is None:
            self.last = counter
            return None
        step = (counter - self.last) % COUNTER_MODULO
        if step == 0:
            return RejectReason.COUNTER_REPEAT
        # A jump re-synchronises, so one lost burst costs one rejected frame, not all of them.
        self.last = counter
        if step > self.max_step:
            return RejectReason.COUNTER_JUMP
        self.lost_frames += step - 1
        return None

    def reset(self) -> None:
        self.last = None


class FrameSupervisor(Generic[V]):
    """Accepts or rejects frames of one ID; remembers the latest valid value and its time."""

    def __init__(self, source: str, frame_id: int, decode: Callable[[can.Message], V],
                 counter_of: Callable[[V], int] | None,
                 plausible: Callable[[V], str | None], *, stale_after_s: float,
                 max_counter_step: int, log_interval_s: float,
                 rejections: RejectionCounter | None = None) -> None:
        self.frame_id = frame_id
        self._decode = decode
        self._counter_of = counter_of
        self._plausible = plausible
        self.stale_after_s = stale_after_s
        self.counter = CounterCheck(max_counter_step)
        self.rejections = rejections or RejectionCounter(
            source, log_interval_s=log_interval_s, logger=log)
        self.latest: V | None = None
        self.last_valid_s: float | None = None
        self._heard_s: float | None = None  # the last frame that reached the counter check
        self.accepted = 0

    def handle(self, msg: can.Message, now: float) -> V | None:
        """The decoded value if `msg` is valid (and now the latest), else None (counted)."""
        if msg.arbitration_id != self.frame_id:
            return None
        try:
            value = self._decode(msg)
        except FrameError as err:
            self.rejections.reject(err.reason, now, msg, err.detail)
            return None
        problem = self._plausible(value)
        if problem is not None:
            self.rejections.reject(RejectReason.OUT_OF_RANGE, now, msg, problem)
            return None
        counter_of = self._counter_of
        if counter_of is not None:
            # Silence, not staleness, resets the counter: rejected repeats count as heard, so
            # a frozen sender can never come back as a "first" frame (the stale test, inline).
            heard_s, self._heard_s = self._heard_s, now
            if heard_s is None or now - heard_s > self.stale_after_s:
                self.counter.last = None
            reason = self.counter.check(counter_of(value))
            if reason is not None:
                self.rejections.reject(reason, now, msg)
                return None
        self.latest = value
        self.last_valid_s = now
        self.accepted += 1
        return value

    def freshness(self, now: float) -> HealthState:
        return freshness(self.last_valid_s, now, self.stale_after_s)

    def age_s(self, now: float) -> float | None:
        return None if self.last_valid_s is None else now - self.last_valid_s


def outside(value: float, limit: float) -> bool:
    """True if |value| > limit (for symmetric plausibility limits)."""
    return abs(value) > limit
