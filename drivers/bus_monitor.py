"""Decode and tally CAN frames by id: what `wirearm monitor` shows (and tests read).

Every frame is decoded with the same codec the drivers and the plant use; per id it keeps the
count, the latest values and a counter check, and it counts rejections (unknown id, bad CRC,
counter jumps, ...) by reason. No bus here: frames go in through `observe`.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Mapping
from typing import Any

import can

from drivers import wirearm_codec as codec
from drivers.config import BusConfig, FrameIds
from drivers.errors import FrameError
from drivers.frame_supervisor import CounterCheck

DECODERS: Mapping[str, Callable[[can.Message], Any]] = {
    "EStop": codec.decode_estop, "DriveCommand": codec.decode_drive_command,
    "Jog": codec.decode_jog, "Target": codec.decode_target,
    "ControllerCommand": codec.decode_controller_command, "Tension": codec.decode_tension,
    "DriveStatus": codec.decode_drive_status, "Heartbeat": codec.decode_heartbeat,
    "TruthTipAngle": codec.decode_truth_tip_angle,
    "TruthTipPosition": codec.decode_truth_tip_position,
}


@dataclasses.dataclass
class _IdStats:
    name: str
    count: int = 0
    latest: dict[str, Any] | None = None
    counter: CounterCheck | None = None


class BusMonitor:
    """Decodes and tallies frames; `report(elapsed_s)` is a JSON-ready summary."""

    def __init__(self, config: BusConfig) -> None:
        self._stats: dict[int, _IdStats] = {}
        self._decoders: dict[int, Callable[[can.Message], Any]] = {}
        for name, frame_id in FrameIds(config).named_ids().items():
            self._decoders[frame_id] = DECODERS[name.rstrip("0123456789")]
            self._stats[frame_id] = _IdStats(name, counter=CounterCheck(
                config.timing.max_counter_step))
        self.rejected: dict[str, int] = {}
        self.frames = 0

    def observe(self, msg: can.Message) -> None:
        self.frames += 1
        reason = self._decode(msg)
        if reason is not None:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _decode(self, msg: can.Message) -> str | None:
        if msg.is_error_frame:
            return "error_frame"
        if msg.is_remote_frame or msg.is_extended_id:
            return "remote_frame" if msg.is_remote_frame else "extended_id"
        stats = self._stats.get(msg.arbitration_id)
        if stats is None:
            stats = self._stats[msg.arbitration_id] = _IdStats("unknown")
        stats.count += 1
        decode = self._decoders.get(msg.arbitration_id)
        if decode is None:
            return "unknown_id"
        try:
            value = decode(msg)
        except FrameError as err:
            return err.reason.value
        stats.latest = plain_values(dataclasses.asdict(value))
        counter = getattr(value, "counter", None)
        if counter is not None and stats.counter is not None:
            problem = stats.counter.check(counter, msg.timestamp)
            return None if problem is None else problem.value
        return None

    def report(self, elapsed_s: float) -> dict[str, Any]:
        per_s = 1.0 / elapsed_s if elapsed_s > 0 else 0.0
        return {
            "duration_s": round(elapsed_s, 3), "frames": self.frames,
            "frames_per_s": round(self.frames * per_s, 1),
            "ids": {f"0x{frame_id:03X}": {"name": s.name, "count": s.count,
                                          "rate_hz": round(s.count * per_s, 1),
                                          "latest": s.latest}
                    for frame_id, s in sorted(self._stats.items()) if s.count},
            "rejected": dict(sorted(self.rejected.items())),
        }


def plain_values(values: dict[str, Any]) -> dict[str, Any]:
    # Enum and flag values by name ("OVERCURRENT|COMMAND_TIMEOUT"), raw value if unnamed.
    return {k: ((v.name or v.value) if isinstance(v, enum.Enum) else v)
            for k, v in values.items()}
