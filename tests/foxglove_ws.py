"""A minimal Foxglove WebSocket protocol client for the live tests (JSON
control messages, binary message data), on the `websockets` package's sync client."""

from __future__ import annotations

import json
import struct
import time
from typing import Any

from websockets.sync.client import ClientConnection, connect

# foxglove-sdk 0.30 answers only this subprotocol (not the older foxglove.websocket.v1).
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # server -> client: op, subscription id u32, log time u64, payload
CLIENT_MESSAGE_DATA = 0x01  # client -> server: op, channel id u32, payload


class FoxgloveClient:
    def __init__(self, port: int) -> None:
        connection = connect(f"ws://127.0.0.1:{port}",
                             subprotocols=[SUBPROTOCOL])  # type: ignore[list-item]
        self.socket: ClientConnection = connection.__enter__()
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # by topic
        self.statuses: list[dict[str, Any]] = []
        self.received: dict[int, list[tuple[int, bytes]]] = {}  # by subscription id
        self._subscriptions: dict[int, str] = {}

    def read_until(self, done: Any, timeout_s: float = 5.0) -> None:
        """Handle incoming messages until done() or the timeout (then AssertionError)."""
        end = time.monotonic() + timeout_s
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError("timed out waiting on the Foxglove server")
            try:
                message = self.socket.recv(timeout=left)
            except TimeoutError:
                continue
            self._handle(message)

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                self._handle(self.socket.recv(timeout=left))
            except TimeoutError:
                return

    def _handle(self, message: str | bytes) -> None:
        if isinstance(message, bytes):
            if message[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from("<IQ", message, 1)
                self.received.setdefault(subscription, []).append((log_time, message[13:]))
            return
        body = json.loads(message)
        op = body.get("op")
        if op == "serverInfo":
            self.server_info = body
        elif op == "advertise":
            for channel in body["channels"]:
                self.channels[channel["topic"]] = channel
        elif op == "status":
            self.statuses.append(body)

    def subscribe(self, topic: str, subscription_id: int) -> None:
        channel = self.channels[topic]
        self.socket.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": subscription_id, "channelId": channel["id"]}]}))
        self._subscriptions[subscription_id] = topic

    def advertise(self, channel_id: int, topic: str, encoding: str = "json",
                  schema_name: str = "geometry_msgs/Twist") -> None:
        self.socket.send(json.dumps({"op": "advertise", "channels": [
            {"id": channel_id, "topic": topic, "encoding": encoding,
             "schemaName": schema_name}]}))

    def unadvertise(self, channel_id: int) -> None:
        self.socket.send(json.dumps({"op": "unadvertise", "channelIds": [channel_id]}))

    def publish(self, channel_id: int, payload: bytes) -> None:
        self.socket.send(struct.pack("<BI", CLIENT_MESSAGE_DATA, channel_id) + payload)

    def close(self) -> None:
        self.socket.close()


def twist(angular_z: float) -> bytes:
    return json.dumps({"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                       "angular": {"x": 0.0, "y": 0.0, "z": angular_z}}).encode()
