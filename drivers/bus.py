"""The one bus factory, and the writer that sends a cycle's frames together.

`open_bus` is the only place in the project that calls `can.Bus(...)`; drivers, the plant and
the tools receive the resulting `can.BusABC`. `ignore_config=True` always: `~/.canrc` and
`CAN_*` environment variables must never change what a robot talks to.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Iterable, Sequence
from typing import Any

import can

from drivers.config import InterfaceConfig
from drivers.errors import BusOpenError
from drivers.health import RejectionCounter, RejectReason

STD_ID_MASK = 0x7FF

log = logging.getLogger("drivers.bus")


def exact_filters(frame_ids: Iterable[int]) -> list[can.typechecking.CanFilter]:
    """One exact-match standard-ID filter per ID (kernel filters on socketcan)."""
    return [{"can_id": frame_id, "can_mask": STD_ID_MASK, "extended": False}
            for frame_id in sorted(set(frame_ids))]


def open_bus(config: InterfaceConfig,
             receive_ids: Iterable[int] | None = None) -> can.BusABC:
    """Open the configured interface; with `receive_ids`, only those IDs are received.

    On socketcan the filters are installed in the kernel, so the process does not even wake for
    other traffic (error frames still arrive: python-can subscribes to all error classes). On
    other interfaces `receive_ids` is ignored: frames for other IDs are counted as unknown by
    the reader instead (see below). Raises `BusOpenError`.
    """
    # Only the kernel filters for real. python-can filters other interfaces in software inside
    # recv(), and recv(timeout=0) then returns None at the first filtered-out frame as if the
    # bus were empty: a non-blocking drain would leave every frame behind it for later cycles
    # (a growing backlog of stale data). There the BusReader's routing does the filtering.
    use_kernel_filters = receive_ids is not None and config.interface == "socketcan"
    filters = exact_filters(receive_ids) if use_kernel_filters and receive_ids else None
    kwargs: dict[str, Any] = {"receive_own_messages": config.receive_own_messages}
    if config.interface not in ("virtual", "socketcan"):
        kwargs["bitrate"] = config.bitrate  # virtual ignores it; socketcan's is set by ip link
    try:
        return can.Bus(channel=config.channel, interface=config.interface,
                       can_filters=filters, ignore_config=True, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as err:
        # python-can reports an unknown interface name as ValueError/ImportError, a missing
        # device as CanInitializationError or OSError: all are "this bus cannot be opened".
        raise BusOpenError(
            f"cannot open {config.interface} bus on channel {config.channel!r}: {err}") from err


class BusWriter:
    """Sends all frames of a cycle in one call; a failed send is counted, never raised."""

    def __init__(self, bus: can.BusABC, *, send_timeout_s: float = 0.0,
                 log_interval_s: float = 1.0) -> None:
        self._bus = bus
        self._send_timeout_s = send_timeout_s
        self.rejections = RejectionCounter("bus.tx", log_interval_s=log_interval_s, logger=log)
        self.frames_sent = 0

    def send_all(self, frames: Sequence[can.Message], now: float) -> int:
        """Send `frames` in order; return how many went out.

        A full transmit queue (ENOBUFS, or python-can's "Transmit buffer full") is counted as
        TX_QUEUE_FULL, anything else python-can raises as TX_ERROR. The remaining frames are
        still tried: the other drive's command may fit, and a missing command is caught by the
        drive's own watchdog rather than by blocking the loop here.
        """
        sent = 0
        for frame in frames:
            try:
                self._bus.send(frame, timeout=self._send_timeout_s)
            except can.CanOperationError as err:
                self.rejections.reject(_send_reason(err), now, frame, str(err))
                continue
            except can.CanError as err:
                self.rejections.reject(RejectReason.TX_ERROR, now, frame, str(err))
                continue
            sent += 1
        self.frames_sent += sent
        return sent


def _send_reason(err: can.CanOperationError) -> RejectReason:
    if err.error_code == errno.ENOBUFS or "buffer full" in str(err).lower():
        return RejectReason.TX_QUEUE_FULL
    return RejectReason.TX_ERROR
