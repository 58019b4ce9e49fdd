"""The receive path: drain every pending frame without blocking and dispatch it by ID.

Bus-level problems (unknown IDs, error/remote/extended/FD frames, receive errors, bus-off and
error-passive reports) are counted here; frame-content problems are counted by the driver that
owns the ID. Nothing raises out of `drain`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Protocol

import can

from drivers.health import Health, HealthState, RejectionCounter, RejectReason
from drivers.rx_clock import ReceptionClock

log = logging.getLogger("drivers.rx")

# SocketCAN error-frame classes (linux/can/error.h), carried in the error frame's ID.
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # data[1]: RX or TX error passive


class Receiver(Protocol):
    """Anything the reader can dispatch to: the drive, load-cell and operator drivers."""

    def receive_ids(self) -> Sequence[int]: ...

    def handle(self, msg: can.Message, now: float) -> bool: ...


class BusReader:
    """Drains `bus` each cycle and hands each frame to the receiver that owns its ID.

    `listeners` (e.g. a `can.Logger` for recording) see every frame, valid or not.
    `max_frames` bounds one drain so a flooded bus cannot hold the loop past its deadline; the
    rest wait for the next cycle. Receivers get each frame's reception time on the loop clock
    (`drivers.rx_clock`, from `msg.timestamp`), not the drain's; with `max_age_s`, a frame
    older than that is dropped (`stale_frame`), except on `keep_ids` (an old e-stop still
    stops). `frame_timestamps=False` takes every frame as received at the drain: for a loop on
    a simulated clock over a bus that stamps wall time (two clocks at different rates).
    """

    def __init__(self, bus: can.BusABC, receivers: Iterable[Receiver], *,
                 listeners: Sequence[Callable[[can.Message], object]] = (),
                 max_frames: int = 256, log_interval_s: float = 1.0,
                 max_age_s: float | None = None, keep_ids: Iterable[int] = (),
                 frame_timestamps: bool = True) -> None:
        self._bus = bus
        self.clock = ReceptionClock(enabled=frame_timestamps)
        self._max_age_s = math.inf if max_age_s is None else max_age_s
        self._keep_ids = frozenset(keep_ids)
        self.stale_frames = 0
        # frame id -> the owning receiver's bound `handle` (looked up once, not per frame)
        self._handlers: dict[int, Callable[[can.Message, float], bool]] = {}
        for receiver in receivers:
            for frame_id in receiver.receive_ids():
                if frame_id in self._handlers:
                    raise ValueError(f"frame id 0x{frame_id:03x} has two receivers")
                self._handlers[frame_id] = receiver.handle
        self._listeners = tuple(listeners)
        self._max_frames = max_frames
        self.rejections = RejectionCounter("bus.rx", log_interval_s=log_interval_s, logger=log)
        self.frames_received = 0
        # Bus-off follows the bus (not a latch): from `bus.state` where the interface tracks
        # it, else from an error frame until a restart report or a valid frame received after
        # it (a controller that is off the bus receives nothing: a forged error frame followed
        # by real traffic is not a bus-off).
        self.bus_off = False
        self.error_passive = False
        self._bus_off_from_state = False
        self.bus_off_recoveries = 0

    def receive_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._handlers))

    def drain(self, now: float) -> int:
        """Receive and dispatch all pending frames (up to `max_frames`); return the count."""
        count = 0
        recv, handlers = self._bus.recv, self._handlers
        clock, max_age_s = self.clock, self._max_age_s
        clock.start_drain(now)
        while count < self._max_frames:
            try:
                msg = recv(timeout=0)
            except can.CanError as err:
                self.rejections.reject(RejectReason.RX_ERROR, now, None, str(err))
                break
            if msg is None:
                break
            count += 1
            received_s = clock.received_s(msg.timestamp, now)
            if now - received_s > max_age_s and msg.arbitration_id not in self._keep_ids:
                self.stale_frames += 1
                self.rejections.reject(RejectReason.STALE_FRAME, now, msg)
                continue
            # `dispatch`, with its usual case (no listener, a data frame of a known ID) inline
            handle = handlers.get(msg.arbitration_id)
            if (handle is None or self._listeners or msg.is_error_frame or msg.is_remote_frame
                    or msg.is_extended_id or msg.is_fd):
                used = self.dispatch(msg, received_s)
            else:
                used = handle(msg, received_s)
            if used and self.bus_off and not self._bus_off_from_state:
                self.bus_off = self.error_passive = False
                self.bus_off_recoveries += 1
                log.warning("bus back: a valid frame after the bus-off report")
        clock.end_drain(now)
        self.frames_received += count
        self._poll_bus_state(now)
        return count

    def dispatch(self, msg: can.Message, now: float) -> bool:
        """Route one frame; True if a receiver used it."""
        for listener in self._listeners:
            listener(msg)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            self.rejections.reject(self._frame_kind_problem(msg, now), now, msg)
            return False
        handle = self._handlers.get(msg.arbitration_id)
        if handle is None:
            self.rejections.reject(RejectReason.UNKNOWN_ID, now, msg)
            return False
        return handle(msg, now)

    def _frame_kind_problem(self, msg: can.Message, now: float) -> RejectReason:
        """Why a frame that is not a classic data frame with an 11-bit ID is refused."""
        if msg.is_error_frame:
            self._note_error_frame(msg, now)
            return RejectReason.ERROR_FRAME
        if msg.is_remote_frame:
            return RejectReason.REMOTE_FRAME
        if msg.is_extended_id:
            return RejectReason.EXTENDED_ID
        return RejectReason.FD_FRAME

    def _note_error_frame(self, msg: can.Message, now: float) -> None:
        error_class = msg.arbitration_id
        if error_class & CAN_ERR_BUSOFF:
            self.bus_off = True
            self.rejections.reject(RejectReason.BUS_OFF, now, msg)
        if error_class & CAN_ERR_CRTL and len(msg.data) > 1 and msg.data[1] & CAN_ERR_CRTL_PASSIVE:
            self.error_passive = True
            self.rejections.reject(RejectReason.ERROR_PASSIVE, now, msg)
        if error_class & CAN_ERR_RESTARTED:
            self.bus_off = False
            self.error_passive = False

    def _poll_bus_state(self, now: float) -> None:
        # Interfaces that track the controller state (PCAN, Kvaser, ...) report it here; the
        # default implementation says ACTIVE. Count transitions into a bad state, not cycles.
        try:
            state = self._bus.state
        except (can.CanError, NotImplementedError):
            return
        bus_off = state is can.BusState.ERROR
        passive = state is can.BusState.PASSIVE
        if bus_off and not self.bus_off:
            self.rejections.reject(RejectReason.BUS_OFF, now, None, "bus state ERROR")
        if passive and not self.error_passive:
            self.rejections.reject(RejectReason.ERROR_PASSIVE, now, None, "bus state PASSIVE")
        if bus_off or passive:
            self.bus_off, self.error_passive = bus_off, passive
            self._bus_off_from_state = bus_off
        elif self._bus_off_from_state:  # the interface says the controller is back
            self.bus_off = self._bus_off_from_state = False
            self.bus_off_recoveries += 1

    def health(self) -> Health:
        """FAULTED while the bus is off; bus-level rejections by reason."""
        state = HealthState.FAULTED if self.bus_off else HealthState.FRESH
        detail = "bus off" if self.bus_off else ("error passive" if self.error_passive else "")
        return Health(state, None, self.frames_received, self.rejections.counts(), detail)
