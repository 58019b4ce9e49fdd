"""What every receiving driver shares: decode, counter check, plausibility, freshness, counts.

A frame is used only if it decodes (DLC, CRC), its values are plausible and its rolling counter
advanced by 1..max_step. Everything else is counted by reason and logged rate-limited; the
caller never sees it.

A counter jump is followed only after `RESYNC_FRAMES` consecutive frames advancing from it
(none from the old counter in between) over `RESYNC_SPAN_S`: replaying two (or a burst of)
recorded frames never moves the reference while the real sender goes on.

Re-synchronisation (AUTOSAR E2E profile 1: a repeated counter is never new data) follows what the
sender did, not whether our data is fresh: while frames keep reaching the counter check, the
counter is kept, so a sender that only repeats one frame (a hung sensor, a gateway replaying its
last buffer) stays rejected and goes stale, and only an advance brings it back. The counter is
forgotten only after `stale_after_s` without any such frame (a rebooted sender starts from any
value): the next frame is then accepted at once, which one-shot events (targets, commands) need.

A repeated counter with other data than the accepted frame (COUNTER_CONFLICT) is not a stuck
sender: a second node sends on the ID, interleaving its frames with the real ones (a forger
taking counter + 1 makes the real frames look like repeats). The source is then not trusted
(`conflicted`) for `CONFLICT_HOLD_S`: its drivers report it FAULTED, whichever frames win.
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Callable
from typing import Generic, TypeVar

import can

from drivers.errors import FrameError
from drivers.health import HealthState, RejectionCounter, RejectReason, freshness
from drivers.wirearm_codec import COUNTER_MODULO

V = TypeVar("V")

# How long a counter conflict (two senders on one ID) leaves the source untrusted.
CONFLICT_HOLD_S = 1.0

log = logging.getLogger("drivers")

# The rolling counter of a decoded frame value (its `counter` field), for `FrameSupervisor`:
# a C-level getter instead of a lambda called for every frame.
COUNTER_OF: Callable[[object], int] = operator.attrgetter("counter")


# A counter jump is followed only after this many consecutive frames advancing from the jumped
# counter, with no frame advancing from the old one in between, spread over RESYNC_SPAN_S: a
# replayed pair (or burst) of recorded frames never becomes the reference while the real
# sender goes on, and a sender that really lost a burst is back after three frames.
RESYNC_FRAMES = 3
RESYNC_SPAN_S = 0.0015


class CounterCheck:
    """Rolling 4-bit counter supervision (AUTOSAR E2E style): repeat and jump detection."""

    def __init__(self, max_step: int) -> None:
        if not 1 <= max_step < COUNTER_MODULO - 1:
            raise ValueError(f"max_step must be in 1..{COUNTER_MODULO - 2}, got {max_step}")
        self.max_step = max_step
        self.last: int | None = None
        self._candidate: int | None = None  # the newest counter of a chain after a jump
        self._candidate_run = 0
        self._candidate_since_s = 0.0
        self.resyncs = 0

    def check(self, counter: int, now: float = 0.0) -> RejectReason | None:
        """None if `counter` is acceptable (and remembered), else the reason."""
        last = self.last
        if last is None:
            self.last = counter
            return None
        step = (counter - last) % COUNTER_MODULO
        if step == 0:
            return RejectReason.COUNTER_REPEAT
        if step <= self.max_step:
            self.last = counter
            self._candidate = None  # the sender we follow goes on: no chain of a jump counts
            return None
        return self._jump(counter, now)

    def _jump(self, counter: int, now: float) -> RejectReason | None:
        candidate = self._candidate
        if candidate is not None and 1 <= (counter - candidate) % COUNTER_MODULO <= self.max_step:
            self._candidate_run += 1
        else:
            self._candidate_run, self._candidate_since_s = 1, now
        self._candidate = counter
        if (self._candidate_run >= RESYNC_FRAMES
                and now - self._candidate_since_s >= RESYNC_SPAN_S):
            self.last, self._candidate = counter, None
            self.resyncs += 1
            return None
        return RejectReason.COUNTER_JUMP

    def reset(self) -> None:
        self.last = None
        self._candidate = None


class FrameSupervisor(Generic[V]):
    """Accepts or rejects frames of one ID; remembers the latest valid value and its time."""

    def __init__(self, source: str, frame_id: int, decode: Callable[[can.Message], V],
                 counter_of: Callable[[V], int] | None,
                 plausible: Callable[[V], str | None], *, stale_after_s: float,
                 max_counter_step: int, log_interval_s: float,
                 rejections: RejectionCounter | None = None,
                 continuous: Callable[[V, V, float], str | None] | None = None) -> None:
        self.frame_id = frame_id
        # (previous value, new value, seconds since the previous) -> a problem or None: the
        # physics a value must obey against the last one (a position cannot jump)
        self._continuous = continuous
        self._decode = decode
        self._counter_of = counter_of
        self._plausible = plausible
        self.stale_after_s = stale_after_s
        self.counter = CounterCheck(max_counter_step)
        self.rejections = rejections or RejectionCounter(
            source, log_interval_s=log_interval_s, logger=log)
        self.latest: V | None = None
        self._latest_data: bytes | bytearray = b""
        self.conflict_s = -1e300  # the last COUNTER_CONFLICT (caller's clock)
        self.conflicts = 0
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
        continuous, latest = self._continuous, self.latest
        if continuous is not None and latest is not None and self.last_valid_s is not None:
            problem = continuous(latest, value, now - self.last_valid_s)
            if problem is not None:
                self.rejections.reject(RejectReason.DISCONTINUOUS, now, msg, problem)
                return None
        counter_of = self._counter_of
        if counter_of is not None:
            # Silence, not staleness, resets the counter: rejected repeats count as heard, so
            # a frozen sender can never come back as a "first" frame (the stale test, inline).
            heard_s, self._heard_s = self._heard_s, now
            check = self.counter
            if heard_s is None or now - heard_s > self.stale_after_s:
                check.last = None
            # `check.check`'s usual case inline (an advance by 1..max_step from a counter
            # it has); a first frame, a repeat or a jump goes to the method, same verdicts.
            counter, last = counter_of(value), check.last
            if last is not None and 0 < (counter - last) % COUNTER_MODULO <= check.max_step:
                check.last, check._candidate = counter, None
                reason = None
            else:
                reason = check.check(counter, now)
            if reason is not None:
                if reason is RejectReason.COUNTER_REPEAT and msg.data != self._latest_data:
                    reason = RejectReason.COUNTER_CONFLICT
                    self.conflict_s = now
                    self.conflicts += 1
                self.rejections.reject(reason, now, msg)
                return None
            self._latest_data = msg.data
        self.latest = value
        self.last_valid_s = now
        self.accepted += 1
        return value

    def conflicted(self, now: float) -> bool:
        """True within `CONFLICT_HOLD_S` of a counter conflict: another node sends here."""
        return now - self.conflict_s <= CONFLICT_HOLD_S

    def freshness(self, now: float) -> HealthState:
        return freshness(self.last_valid_s, now, self.stale_after_s)


# Besides the speed limit times the time between two accepted frames: two frames of one
# sender can arrive in one drain (no time between them), and the encoder's count.
CONTINUITY_MARGIN_S = 0.005


def position_jump(previous_rad: float, position_rad: float, elapsed_s: float,
                  velocity_limit_rad_s: float) -> str | None:
    """A problem if the position moved further than the velocity limit allows in `elapsed_s`
    (plus `CONTINUITY_MARGIN_S`): a spoofed or corrupted position, not a motion."""
    allowed = velocity_limit_rad_s * (max(elapsed_s, 0.0) + CONTINUITY_MARGIN_S)
    if abs(position_rad - previous_rad) > allowed:
        return (f"position {position_rad:g} rad is {position_rad - previous_rad:+g} rad from "
                f"{previous_rad:g} after {elapsed_s:g} s (at most {allowed:g})")
    return None


def outside(value: float, limit: float) -> bool:
    """True if |value| > limit (for symmetric plausibility limits)."""
    return abs(value) > limit
