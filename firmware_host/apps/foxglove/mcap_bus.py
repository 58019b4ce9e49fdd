"""`wirearm monitor --record bus.mcap`: the decoded bus as MCAP (the optional foxglove extra).

Every received frame goes to `/can/frames` (id, dlc, data as hex, flags), and each frame that
decodes goes to `/can/<Name>` (`/can/Jog`, `/can/DriveStatus1`, ...) with the codec's fields,
enums by name, as JSON. Log time is the frame's receive timestamp. Frames that do not decode
are only in `/can/frames`, with the reason in `rejected`.
"""

from __future__ import annotations

import dataclasses
import enum
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can

from drivers.errors import FrameError
from firmware_host.apps.foxglove.sdk import require_foxglove

FRAMES_TOPIC = "/can/frames"
_FRAME_SCHEMA = {
    "title": "wirearm.CanFrame", "type": "object",
    "properties": {"timestamp_s": {"type": "number"}, "id": {"type": "integer"},
                   "dlc": {"type": "integer"}, "data": {"type": "string"},
                   "is_error_frame": {"type": "boolean"}, "is_remote_frame": {"type": "boolean"},
                   "is_extended_id": {"type": "boolean"},
                   "decoded_as": {"type": ["string", "null"]},
                   "rejected": {"type": ["string", "null"]}},
}


def _plain(value: Any) -> Any:
    return (value.name or value.value) if isinstance(value, enum.Enum) else value


class McapBusRecorder:
    """A monitor listener: `recorder(msg)` for each frame, `stop()` to finish the file."""

    def __init__(self, path: Path,
                 decoders: Mapping[int, tuple[str, Callable[[can.Message], Any]]]) -> None:
        sdk = require_foxglove("monitor --record *.mcap")
        self._context = sdk.Context()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = sdk.open_mcap(path, allow_overwrite=True, context=self._context)
        self._sdk = sdk
        self._decoders = decoders
        self._frames = self._channel(FRAMES_TOPIC, _FRAME_SCHEMA)
        self._decoded: dict[str, Any] = {}
        self.recorded = 0

    def _channel(self, topic: str, schema: dict[str, Any]) -> Any:
        sdk = self._sdk
        return sdk.Channel(topic, schema=sdk.Schema(
            name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()),
            message_encoding="json", context=self._context)

    def __call__(self, msg: can.Message) -> None:
        stamp = round(msg.timestamp * 1e9)
        name, fields, reason = self._decode(msg)
        frame = {"timestamp_s": msg.timestamp, "id": msg.arbitration_id, "dlc": msg.dlc,
                 "data": bytes(msg.data).hex(), "is_error_frame": msg.is_error_frame,
                 "is_remote_frame": msg.is_remote_frame, "is_extended_id": msg.is_extended_id,
                 "decoded_as": name if fields is not None else None, "rejected": reason}
        self._frames.log(json.dumps(frame).encode(), log_time=stamp)
        if name is not None and fields is not None:
            channel = self._decoded.get(name)
            if channel is None:
                channel = self._decoded[name] = self._channel(
                    f"/can/{name}", {"title": f"wirearm.{name}", "type": "object"})
            channel.log(json.dumps(fields, allow_nan=True).encode(), log_time=stamp)
        self.recorded += 1

    def _decode(self, msg: can.Message) -> tuple[str | None, dict[str, Any] | None, str | None]:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return None, None, "not a data frame"
        entry = self._decoders.get(msg.arbitration_id)
        if entry is None:
            return None, None, "unknown_id"
        name, decode = entry
        try:
            value = decode(msg)
        except FrameError as err:
            return name, None, err.reason.value
        return name, {k: _plain(v) for k, v in dataclasses.asdict(value).items()}, None

    def stop(self) -> None:
        self._writer.close()
