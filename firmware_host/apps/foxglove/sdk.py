"""The foxglove-sdk calls the telemetry modules share: the import with its install hint, JSON
and protobuf channels, an MCAP writer with attachments, the WebSocket server."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

from firmware_host.apps.foxglove import channels as fc
from firmware_host.errors import UserError

if TYPE_CHECKING:
    import foxglove

EXTRA_HINT = "pip install 'wirearm[foxglove]' (foxglove-sdk and mcap)"


def require_foxglove(what: str) -> ModuleType:
    """The foxglove-sdk module, or a UserError naming the extra to install."""
    try:
        import foxglove
    except ImportError as err:
        raise UserError(f"{what} needs the optional foxglove-sdk package: {EXTRA_HINT}") from err
    return foxglove


def json_channel(context: foxglove.Context, topic: str,
                 schema: dict[str, Any]) -> foxglove.Channel:
    """A JSON channel with its JSON schema (named by the schema's title)."""
    import foxglove

    return foxglove.Channel(topic, schema=foxglove.Schema(
        name=schema["title"], encoding="jsonschema", data=fc.encode(schema)),
        message_encoding="json", context=context)


def proto_channel(context: foxglove.Context, topic: str, message_type: Any) -> foxglove.Channel:
    """A channel of a foxglove-sdk message type (protobuf: the SDK's own encoding)."""
    import foxglove

    return foxglove.Channel(topic, schema=message_type.get_schema(),
                            message_encoding="protobuf", context=context)


def open_mcap_file(path: Path, context: foxglove.Context, attachments: Sequence[Path],
                   metadata: Mapping[str, str]) -> Any:
    """An MCAP writer on `context`, with the files attached and a `wirearm` metadata record."""
    import foxglove

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        writer = foxglove.open_mcap(path, allow_overwrite=True, context=context)
    except Exception as err:  # the SDK raises its own error type for I/O failures
        raise UserError(f"cannot write the MCAP log {path}: {err}") from err
    now_ns = time.time_ns()
    for attachment in attachments:
        try:
            data = attachment.read_bytes()
        except OSError as err:
            raise UserError(f"cannot read {attachment} to attach it: {err.strerror}") from err
        writer.attach(log_time=now_ns, create_time=now_ns, name=attachment.name,
                      media_type="application/yaml", data=data)
    writer.write_metadata("wirearm", dict(metadata))
    return writer


def start_live_server(server_at: tuple[str, int], context: foxglove.Context,
                      listener: Any = None) -> Any:
    """The WebSocket server on `context`; client publishing (JSON) when there is a listener."""
    import foxglove
    from foxglove.websocket import Capability

    host, port = server_at
    try:
        return foxglove.start_server(
            name="wirearm", host=host, port=port, context=context,
            capabilities=[Capability.ClientPublish] if listener is not None else [],
            supported_encodings=["json"], server_listener=listener)
    except Exception as err:
        raise UserError(f"--foxglove {host}:{port}: cannot listen there: {err}") from err
