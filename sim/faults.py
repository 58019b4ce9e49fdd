"""Fault injection specs and their string form `KIND[@START_S][:key=value,...]`.

Examples: `wire-break@3`, `motor-fault@2.5:device=2`, `drop-frames@1:fraction=0.3,duration=2`,
`delay-frames@1:delay=0.02`, `silent-bus@4`. `wirearm demo --inject FAULT@T` and
`wirearm sim --inject ...` both use `parse_fault`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class FaultKind(enum.Enum):
    """What goes wrong. Values are the names used in the string form."""

    LOADCELL_SILENT = "loadcell-silent"  # the load cell sends nothing
    WIRE_BREAK = "wire-break"  # the wire's tension drops to zero for good
    MOTOR_FAULT = "motor-fault"  # the drive latches OVERCURRENT and holds
    BAD_CRC = "bad-crc"  # the load cell's tension frames carry a wrong CRC byte
    DROP_FRAMES = "drop-frames"  # each plant frame is lost with probability `fraction`
    DELAY_FRAMES = "delay-frames"  # every plant frame leaves `delay` seconds late
    STUCK_MOTOR = "stuck-motor"  # the pulley jams; the drive still reports ENABLED
    SENSOR_SATURATION = "sensor-saturation"  # the load cell reads full scale, SATURATED flag
    SENSOR_FAULT = "sensor-fault"  # the load cell reports SENSOR_FAULT
    SILENT_BUS = "silent-bus"  # the plant sends nothing at all (truth frames excepted)


BUS_WIDE = frozenset({FaultKind.DROP_FRAMES, FaultKind.DELAY_FRAMES, FaultKind.SILENT_BUS})


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault: active from `start_s` for `duration_s` (None: for good).

    `device` is 1 or 2 (the drive, wire or load cell) or 0 for both; bus-wide kinds ignore it.
    `fraction` is the drop probability of `drop-frames`, `delay_s` the lag of `delay-frames`.
    """

    kind: FaultKind
    start_s: float = 0.0
    duration_s: float | None = None
    device: int = 1
    fraction: float = 1.0
    delay_s: float = 0.01

    def __post_init__(self) -> None:
        if not math.isfinite(self.start_s) or self.start_s < 0.0:
            raise ValueError(f"fault start must be a time >= 0 s, got {self.start_s!r}")
        if self.duration_s is not None and not self.duration_s > 0.0:
            raise ValueError(f"fault duration must be > 0 s, got {self.duration_s!r}")
        if self.device not in (0, 1, 2):
            raise ValueError(f"fault device must be 0 (both), 1 or 2, got {self.device!r}")
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"fault fraction must be in [0, 1], got {self.fraction!r}")
        if not 0.0 <= self.delay_s <= 10.0:
            raise ValueError(f"fault delay must be in [0, 10] s, got {self.delay_s!r}")

    def active(self, now_s: float) -> bool:
        if now_s < self.start_s:
            return False
        return self.duration_s is None or now_s < self.start_s + self.duration_s

    def hits(self, index: int) -> bool:
        """Whether device `index` (0-based) is affected."""
        return self.kind in BUS_WIDE or self.device in (0, index + 1)

    def __str__(self) -> str:
        text = f"{self.kind.value}@{self.start_s:g}"
        options = [f"device={self.device}"] if self.device != 1 else []
        if self.duration_s is not None:
            options.append(f"duration={self.duration_s:g}")
        if self.kind is FaultKind.DROP_FRAMES:
            options.append(f"fraction={self.fraction:g}")
        if self.kind is FaultKind.DELAY_FRAMES:
            options.append(f"delay={self.delay_s:g}")
        return text + (":" + ",".join(options) if options else "")


_OPTION_FIELDS = {"device": "device", "duration": "duration_s", "fraction": "fraction",
                  "delay": "delay_s"}


def fault_kinds() -> list[str]:
    return [kind.value for kind in FaultKind]


def parse_fault(text: str) -> FaultSpec:
    """`KIND[@START_S][:key=value,...]` -> FaultSpec; ValueError names what is wrong."""
    head, _, options = text.strip().partition(":")
    name, _, start = head.partition("@")
    try:
        kind = FaultKind(name.strip())
    except ValueError:
        raise ValueError(f"unknown fault {name!r} in {text!r}; kinds: "
                         + ", ".join(fault_kinds())) from None
    values: dict[str, float | int | None] = {"start_s": _number(text, "start", start or "0")}
    for option in filter(None, (o.strip() for o in options.split(","))):
        key, sep, value = option.partition("=")
        if not sep or key not in _OPTION_FIELDS:
            raise ValueError(f"bad fault option {option!r} in {text!r}; options: "
                             + ", ".join(f"{k}=..." for k in _OPTION_FIELDS))
        number = _number(text, key, value)
        values[_OPTION_FIELDS[key]] = int(number) if key == "device" else number
    if kind in BUS_WIDE and "device" not in values:
        values["device"] = 0
    return FaultSpec(kind, **values)  # type: ignore[arg-type]


def _number(text: str, key: str, value: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise ValueError(f"fault {key} {value!r} in {text!r} is not a number") from None
    if not math.isfinite(number):
        raise ValueError(f"fault {key} {value!r} in {text!r} must be finite")
    return number
