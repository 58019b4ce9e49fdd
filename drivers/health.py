"""Health as a value: freshness states, rejection reasons, counted and rate-limited logging.

Nothing here reads a clock. Every call that needs the time takes `now`, monotonic seconds from
the caller, so a lock-step simulation sees exactly the same health as the real-time loop.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import can


class HealthState(enum.Enum):
    """What a device's latest data is worth to the controller."""

    FRESH = "fresh"  # a valid frame arrived within the freshness window
    STALE = "stale"  # nothing valid within the window (or never)
    FAULTED = "faulted"  # fresh, but the device itself reports a fault


class RejectReason(enum.Enum):
    """Why a frame (or a send) was not used. Values are stable names for logs and JSON."""

    UNKNOWN_ID = "unknown_id"
    EXTENDED_ID = "extended_id"
    FD_FRAME = "fd_frame"
    REMOTE_FRAME = "remote_frame"
    ERROR_FRAME = "error_frame"
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    COUNTER_REPEAT = "counter_repeat"
    COUNTER_JUMP = "counter_jump"
    # The counter of the last accepted frame again, with other data: two senders on one ID
    COUNTER_CONFLICT = "counter_conflict"
    OUT_OF_RANGE = "out_of_range"
    DISCONTINUOUS = "discontinuous"  # a position further from the last than its speed allows
    RX_ERROR = "rx_error"
    STALE_FRAME = "stale_frame"  # older than the freshness window when drained (a backlog)
    TX_QUEUE_FULL = "tx_queue_full"
    TX_ERROR = "tx_error"
    BUS_OFF = "bus_off"
    ERROR_PASSIVE = "error_passive"


@dataclass(frozen=True)
class Health:
    """A snapshot of one device's (or the bus's) health."""

    state: HealthState
    last_valid_s: float | None  # caller's clock at the last valid frame; None if never
    accepted: int  # valid frames used
    rejected: Mapping[RejectReason, int] = field(default_factory=dict)
    detail: str = ""

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


def freshness(last_valid_s: float | None, now: float, stale_after_s: float) -> HealthState:
    """FRESH if the last valid frame is no older than `stale_after_s` at `now`, else STALE."""
    if last_valid_s is None or now - last_valid_s > stale_after_s:
        return HealthState.STALE
    return HealthState.FRESH


class RejectionCounter:
    """Counts rejections by reason and logs each reason at most once per `log_interval_s`.

    A bus flooded with bad frames must not flood the log (or cost the loop its deadline), but the
    first occurrence and a periodic count with the offending frame are what an operator needs.
    """

    def __init__(self, source: str, *, log_interval_s: float = 1.0,
                 logger: logging.Logger | None = None) -> None:
        self.source = source
        self._log_interval_s = log_interval_s
        self._logger = logger or logging.getLogger("drivers")
        self._counts: dict[RejectReason, int] = {}
        # The read-only copy `counts` hands out, rebuilt only after a rejection (None: stale):
        # health is asked for every cycle, and rejections are rare.
        self._counts_view: Mapping[RejectReason, int] | None = None
        self._unlogged: dict[RejectReason, int] = {}
        self._last_log_s: dict[RejectReason, float] = {}

    def reject(self, reason: RejectReason, now: float, msg: can.Message | None = None,
               detail: str = "") -> None:
        self._counts[reason] = self._counts.get(reason, 0) + 1
        self._counts_view = None
        self._unlogged[reason] = self._unlogged.get(reason, 0) + 1
        last = self._last_log_s.get(reason)
        if last is not None and now - last < self._log_interval_s:
            return
        self._logger.warning(
            "%s: rejected %s x%d (total %d)%s: %s", self.source, reason.value,
            self._unlogged[reason], self._counts[reason], f" ({detail})" if detail else "", msg,
        )
        self._last_log_s[reason] = now
        self._unlogged[reason] = 0

    def counts(self) -> Mapping[RejectReason, int]:
        """A read-only copy of the counts so far."""
        if self._counts_view is None:
            self._counts_view = MappingProxyType(dict(self._counts))
        return self._counts_view

    def count(self, reason: RejectReason) -> int:
        return self._counts.get(reason, 0)
