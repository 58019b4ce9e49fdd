"""What was heard in the listening window, per CAN id: counts, periods, gaps, bus load.

Pure: the frames come as `(time_s, can.Message)` pairs with the caller's timestamps (the
kernel's receive time on socketcan, a chosen time in tests), never a clock read here.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import can

from drivers.busload import classic_frame_bits

Heard = tuple[float, can.Message]  # (receive time s, frame)
T = TypeVar("T")


@dataclass
class IdTraffic:
    """Every data frame heard on one 11-bit id."""

    frame_id: int
    times_s: list[float] = field(default_factory=list)
    frames: list[can.Message] = field(default_factory=list)
    dlcs: Counter[int] = field(default_factory=Counter)

    @property
    def count(self) -> int:
        return len(self.frames)

    def intervals_s(self) -> list[float]:
        return [b - a for a, b in zip(self.times_s, self.times_s[1:], strict=False)]

    def median_period_s(self) -> float | None:
        intervals = self.intervals_s()
        return statistics.median(intervals) if intervals else None

    def max_gap_s(self) -> float | None:
        intervals = self.intervals_s()
        return max(intervals) if intervals else None

    def decoded(self, decode: Callable[[can.Message], T],
                errors: tuple[type[Exception], ...]) -> tuple[list[tuple[float, T]],
                                                            Counter[str]]:
        """(time, value) of each frame that decodes, and the failures by reason text."""
        values: list[tuple[float, T]] = []
        failures: Counter[str] = Counter()
        for time_s, msg in zip(self.times_s, self.frames, strict=True):
            try:
                values.append((time_s, decode(msg)))
            except errors as err:
                reason = getattr(err, "reason", None)
                failures[getattr(reason, "value", type(err).__name__)] += 1
        return values, failures


@dataclass
class Traffic:
    """The listening window's frames, sorted by kind and id."""

    start_s: float
    end_s: float
    by_id: dict[int, IdTraffic] = field(default_factory=dict)
    error_frames: list[Heard] = field(default_factory=list)
    remote_frames: int = 0
    extended_frames: int = 0
    fd_frames: int = 0
    bits: int = 0  # worst-case stuffed bits of every frame heard

    @property
    def duration_s(self) -> float:
        return max(self.end_s - self.start_s, 1e-9)

    @property
    def data_frames(self) -> int:
        return sum(t.count for t in self.by_id.values())

    def heard(self, frame_id: int) -> IdTraffic | None:
        return self.by_id.get(frame_id)

    def rate_hz(self, frame_id: int) -> float:
        traffic = self.by_id.get(frame_id)
        return 0.0 if traffic is None else traffic.count / self.duration_s

    def gap_to_end_s(self, frame_id: int) -> float:
        """Silence from the id's last frame to the end of the window (all of it if never)."""
        traffic = self.by_id.get(frame_id)
        last = self.start_s if traffic is None or not traffic.times_s else traffic.times_s[-1]
        return self.end_s - last


def collect(frames: Iterable[Heard], start_s: float, end_s: float) -> Traffic:
    """Sort `frames` heard between `start_s` and `end_s` into a `Traffic`."""
    traffic = Traffic(start_s, end_s)
    for time_s, msg in sorted(frames, key=lambda heard: heard[0]):
        if msg.is_error_frame:
            traffic.error_frames.append((time_s, msg))
            continue
        if msg.is_fd:
            traffic.fd_frames += 1
            continue
        dlc = min(len(msg.data), 8) if not msg.is_remote_frame else min(msg.dlc, 8)
        # An extended frame carries 18 more id bits and 2 more control bits (SRR, IDE).
        extra = 20 if msg.is_extended_id else 0
        traffic.bits += classic_frame_bits(0 if msg.is_remote_frame else dlc) + extra
        if msg.is_remote_frame:
            traffic.remote_frames += 1
            continue
        if msg.is_extended_id:
            traffic.extended_frames += 1
            continue
        entry = traffic.by_id.setdefault(msg.arbitration_id, IdTraffic(msg.arbitration_id))
        entry.times_s.append(time_s)
        entry.frames.append(msg)
        entry.dlcs[len(msg.data)] += 1
    return traffic


def node_entry(traffic: Traffic, frame_id: int, name: str, device: str,
               protocol: str) -> dict[str, object]:
    """The JSON `nodes` entry of one heard id."""
    heard = traffic.by_id.get(frame_id)
    period = heard.median_period_s() if heard else None
    gap = heard.max_gap_s() if heard else None
    return {"id": f"0x{frame_id:03X}", "name": name, "device": device, "protocol": protocol,
            "count": heard.count if heard else 0,
            "rate_hz": round(traffic.rate_hz(frame_id), 1),
            "period_s": None if period is None else round(period, 6),
            "max_gap_s": None if gap is None else round(gap, 6),
            "dlc": sorted(heard.dlcs) if heard else []}


def fmt_period(period_s: float | None) -> str:
    if period_s is None or not math.isfinite(period_s):
        return "n/a"
    return f"{period_s * 1e3:.1f} ms"


def counter_steps(counters: Sequence[int], modulo: int = 16) -> list[int]:
    """The advance of a rolling counter from each frame to the next (0 = a repeat)."""
    return [(b - a) % modulo for a, b in itertools.pairwise(counters)]
