"""Remote jog: Foxglove's Teleop panel as a second jog source beside the CAN pendant.

The panel publishes `geometry_msgs/Twist`-shaped JSON on `TELEOP_TOPIC` while a button is
held, through the WebSocket server's client-publish capability. `angular.z` (rad/s, counter-
clockwise: the arm's tip-angle sense) is the tip-angle rate; the other axes are ignored.

It enters the controller where the pendant's jog does: the executive's read phase asks
`RemoteJog.jog(now)` for a `drivers.jog.JogReading`, and the snapshot, the watchdog and the
target generator take it as they take the pendant's (same rate and acceleration limits, same
reachable clamp, same plausibility limit as a jog frame). Messages are stamped when the loop
reads them, on the loop's clock, so freshness is measured in the loop's time (simulated time
in a lock-step run) with the pendant's `jog_stale_after_s`.

The panel has no deadman bit: it sends nothing when its button is let go. So for a remote
session, silence for `jog_stale_after_s` is the release: the rate drops to 0 and the target
stops under the acceleration limit, and the reading is "released, fresh" for that cycle, not
"stale while held" (which the watchdog would take for a dead pendant, JOG_LOST). The pendant
wins while its deadman is held; an e-stop request ends a remote session and refuses more.

`RemoteJog` is thread-safe: `receive` runs on the server's thread, `jog` on the loop's.
Nothing here imports foxglove-sdk; `TeleopListener` is the server's listener by its shape.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

from drivers.jog import JogReading
from firmware_host.apps.foxglove.channels import TELEOP_TOPIC

log = logging.getLogger("firmware_host.remote_jog")

_RELEASED = JogReading(0.0, False, True)

# Why a client message was not used (counted per reason; the keys are public: docs/telemetry.md).
REJECT_REASONS = ("not_allowed", "malformed", "unknown_topic", "unknown_channel",
                  "unsupported_encoding", "beyond_limit", "other_client", "estop", "error")


class RemoteJog:
    """The newest remote jog rate, its freshness on the loop's clock, and session bookkeeping."""

    def __init__(self, *, allowed: bool, jog_rate_limit_rad_s: float,
                 stale_after_s: float) -> None:
        self.allowed = allowed
        self.jog_rate_limit_rad_s = jog_rate_limit_rad_s
        self.stale_after_s = stale_after_s
        self._lock = threading.Lock()
        self._sequence = 0          # messages stored (the loop compares it with what it saw)
        self._rate_rad_s = 0.0
        self._client: int | None = None
        self.accepted = 0
        self.superseded = 0         # stored, then replaced before the loop read them (a flood)
        self.rejected: Counter[str] = Counter()
        # Loop side.
        self._seen_sequence = 0
        self._fresh_until_s = -math.inf
        self._session_client: int | None = None
        self.sessions = 0

    # -- the server's thread -------------------------------------------------------------
    def receive(self, client_id: int, data: bytes) -> bool:
        """A Teleop message from a client; True if it was stored. Never raises."""
        if not self.allowed:
            return self._reject("not_allowed")
        rate = twist_rate_rad_s(data)
        if rate is None:
            return self._reject("malformed")
        if abs(rate) > self.jog_rate_limit_rad_s:
            return self._reject("beyond_limit")
        with self._lock:
            if self._client is not None and self._client != client_id and self._session_live():
                self.rejected["other_client"] += 1
                return False
            if self._sequence != self._seen_sequence:
                self.superseded += 1
            self._client = client_id
            self._rate_rad_s = rate
            self._sequence += 1
            self.accepted += 1
        return True

    def reject(self, reason: str) -> None:
        """Count a message the listener could not route (unknown topic, channel, encoding)."""
        self._reject(reason)

    def client_gone(self, client_id: int) -> None:
        """The client unadvertised its channel or disconnected: its session ends now."""
        with self._lock:
            if self._client == client_id:
                self._client = None
                self._rate_rad_s = 0.0
                self._sequence += 1  # a fresh "rate 0" the loop will read as the release

    def _reject(self, reason: str) -> bool:
        with self._lock:
            self.rejected[reason] += 1
        return False

    def _session_live(self) -> bool:
        return self._session_client is not None

    # -- the loop's thread ---------------------------------------------------------------
    def jog(self, now: float, *, refuse: bool = False) -> JogReading | None:
        """This cycle's remote reading, or None when no remote session is on (the caller then
        uses the pendant's). `refuse` (an e-stop is requested) ends a session at once."""
        with self._lock:
            sequence, rate, client = self._sequence, self._rate_rad_s, self._client
        new = sequence != self._seen_sequence
        if new:
            self._seen_sequence = sequence
            if client is not None:
                self._fresh_until_s = now + self.stale_after_s
        fresh = client is not None and now <= self._fresh_until_s and rate != 0.0
        if refuse and fresh:
            if new:  # counted per message refused, not per cycle
                with self._lock:
                    self.rejected["estop"] += 1
            fresh = False
        if fresh:
            if self._session_client is None:
                self._session_client = client
                self.sessions += 1
                log.warning("remote jog session started by Foxglove client %s at t = %.3f s",
                            client, now)
            return JogReading(rate, True, True)
        if self._session_client is not None:
            reason = ("e-stop" if refuse else "client gone" if client is None
                      else "released (rate 0)" if rate == 0.0
                      else f"released (no message for {1e3 * self.stale_after_s:g} ms)")
            log.warning("remote jog session of Foxglove client %s ended at t = %.3f s: %s",
                        self._session_client, now, reason)
            self._session_client = None
            self._fresh_until_s = -math.inf
            return _RELEASED  # the release, on a live stream: not a lost pendant
        return None

    @property
    def active(self) -> bool:
        return self._session_client is not None

    @property
    def rate_rad_s(self) -> float:
        return self._rate_rad_s if self.active else 0.0

    def status(self) -> dict[str, Any]:
        """Counters for the live view and the command's summary (keys: docs/telemetry.md)."""
        with self._lock:
            rejected = dict(self.rejected)
        return {"allowed": self.allowed, "active": self.active, "rate_rad_s": self.rate_rad_s,
                "accepted": self.accepted, "superseded": self.superseded,
                "refused": sum(rejected.values()), "sessions": self.sessions,
                "rejected": rejected}


def twist_rate_rad_s(data: bytes) -> float | None:
    """`angular.z` of a geometry_msgs/Twist-shaped JSON message, or None if it is not one."""
    try:
        message = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    if not isinstance(message, dict):
        return None
    angular = message.get("angular")
    if not isinstance(angular, dict):
        return None
    value = angular.get("z", 0.0)
    # bool is an int: true is not a rate.
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    rate = float(value)
    return rate if math.isfinite(rate) else None


class _Client(Protocol):
    id: int


class _ClientChannel(Protocol):
    id: int
    topic: str
    encoding: str


class TeleopListener:
    """The WebSocket server's listener (foxglove.websocket.ServerListener by shape): routes a
    client's messages on `TELEOP_TOPIC` to `RemoteJog`, counts everything else. Its callbacks
    run on the server's thread and never raise."""

    def __init__(self, remote: RemoteJog, topic: str = TELEOP_TOPIC) -> None:
        self.remote = remote
        self.topic = topic
        self._channels: dict[tuple[int, int], tuple[str, str]] = {}
        # Set once the server runs: tells a client that advertises the Teleop topic when
        # remote jog is off (a status line in Foxglove's problems list).
        self.notify: Callable[[str], None] | None = None

    def on_client_advertise(self, client: _Client, channel: _ClientChannel) -> None:
        self._channels[(client.id, channel.id)] = (channel.topic, channel.encoding)
        if channel.topic == self.topic and not self.remote.allowed and self.notify is not None:
            try:
                self.notify("wirearm: remote jog is off; the controller refuses Teleop "
                            "messages (start it with --allow-remote-jog)")
            except Exception:
                log.exception("could not tell the client that remote jog is off")

    def on_client_unadvertise(self, client: _Client, client_channel_id: int) -> None:
        topic, _ = self._channels.pop((client.id, client_channel_id), ("", ""))
        if topic == self.topic:
            self.remote.client_gone(client.id)

    def on_message_data(self, client: _Client, client_channel_id: int, data: bytes) -> None:
        try:
            known = self._channels.get((client.id, client_channel_id))
            if known is None:
                self.remote.reject("unknown_channel")
            elif known[0] != self.topic:
                self.remote.reject("unknown_topic")
            elif known[1] != "json":
                self.remote.reject("unsupported_encoding")
            else:
                self.remote.receive(client.id, bytes(data))
        except Exception:  # the server's thread must survive anything a client sends
            log.exception("remote jog message not handled")
            self.remote.reject("error")
