"""Load-cell driver: wire tension with its time of arrival, freshness, plausibility, saturation."""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any

from drivers.config import BusConfig, FrameIds
from drivers.frame_supervisor import CONFLICT_HOLD_S, FrameSupervisor
from drivers.health import Health, HealthState
from drivers.supervised import SupervisedDevice
from drivers.wirearm_codec import TensionFlag, tension_fields


@dataclass(frozen=True)
class TensionReading:
    tension_n: float
    received_s: float  # caller's clock when the frame was drained
    saturated: bool  # the true tension is at or beyond tension_n
    sensor_fault: bool


_SATURATED = int(TensionFlag.SATURATED)
_SENSOR_FAULT = int(TensionFlag.SENSOR_FAULT)
# A frame is kept as `codec.tension_fields` gives it, [tension_n, flags, counter]: a `Tension`
# per frame would cost more than the frame's whole decode and supervision.
_TENSION_N, _FLAGS, _COUNTER = 0, 1, 2
_COUNTER_OF = operator.itemgetter(_COUNTER)


class LoadCell(SupervisedDevice[list[Any]]):
    """One wire's load cell. Implausible, corrupted, repeated or jumped frames are never used."""

    def __init__(self, name: str, frame_id: int, *, tension_min_n: float, tension_max_n: float,
                 stale_after_s: float, max_counter_step: int = 2,
                 log_interval_s: float = 1.0) -> None:
        if not tension_min_n < tension_max_n:
            raise ValueError(f"tension_min_n {tension_min_n} must be below {tension_max_n}")
        self.name = name
        self._min_n = tension_min_n
        self._max_n = tension_max_n
        self._rx = FrameSupervisor(
            name, frame_id, tension_fields, _COUNTER_OF, self._implausible,
            stale_after_s=stale_after_s, max_counter_step=max_counter_step,
            log_interval_s=log_interval_s)

    @classmethod
    def from_config(cls, config: BusConfig, index: int) -> LoadCell:
        return cls(f"loadcell{index + 1}", FrameIds(config).tension[index],
                   tension_min_n=config.limits.tension_min_n,
                   tension_max_n=config.limits.tension_max_n,
                   stale_after_s=config.timing.tension_stale_after_s,
                   max_counter_step=config.timing.max_counter_step,
                   log_interval_s=config.timing.log_interval_s)

    def _implausible(self, fields: list[Any]) -> str | None:
        tension_n = fields[_TENSION_N]
        if not self._min_n <= tension_n <= self._max_n:
            return f"{tension_n:g} N outside [{self._min_n:g}, {self._max_n:g}] N"
        return None

    def reading(self) -> TensionReading | None:
        """The latest valid tension, or None before the first. Check `health` for its age."""
        reading = self.latest_reading()
        if reading is None:
            return None
        latest, received_s = reading
        flags = int(latest[_FLAGS])  # plain int masks: an IntFlag `&` costs ~0.5 us a test
        return TensionReading(latest[_TENSION_N], received_s, bool(flags & _SATURATED),
                              bool(flags & _SENSOR_FAULT))

    def tension_n(self) -> float | None:
        """Just the latest valid tension (N), or None before the first (the loop's fast path:
        no `TensionReading` built). Check `health` for its age."""
        latest = self._rx.latest
        return None if latest is None else latest[_TENSION_N]

    def health(self, now: float) -> Health:
        """FAULTED while the latest frame reports saturation or a sensor fault."""
        state = self.health_state(now)
        latest = self._rx.latest
        detail = ""
        if state is HealthState.FAULTED and latest is not None:
            detail = f"flags {latest[_FLAGS]!r}"
        return self.health_record(state, detail)

    def health_state(self, now: float) -> HealthState:
        """`health(now).state` alone, without building the `Health` (the loop's fast path)."""
        rx = self._rx
        received_s, latest = rx.last_valid_s, rx.latest
        # `rx.freshness(now)`, inline: this runs for both cells every cycle
        if received_s is None or latest is None or now - received_s > rx.stale_after_s:
            return HealthState.STALE
        if latest[_FLAGS] != 0 or now - rx.conflict_s <= CONFLICT_HOLD_S:  # rx.conflicted
            return HealthState.FAULTED
        return HealthState.FRESH
