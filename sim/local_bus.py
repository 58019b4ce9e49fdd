"""An in-process CAN segment for the lock-step harness: `LocalHub` and its `LocalBus` ends.

    hub = LocalHub(clock=sim_clock)
    plant_bus = hub.endpoint(receive_ids=ids.plant_receive_ids())
    controller_bus = hub.endpoint()            # everything the others send
    pendant = hub.endpoint(receive_ids=())     # send only
    ...
    for bus in (plant_bus, controller_bus, pendant): bus.shutdown()

What one end sends, every other open end whose filter takes it receives, in order, as a fresh
`can.Message` (its own `bytearray`, `is_rx`, the hub's channel and the hub clock's timestamp):
python-can's `virtual` interface does the same with a `copy.deepcopy` per frame and receiver
and a locked `queue.Queue`, which was a fifth of a lock-step run. Filters act when a frame is
sent, so a filtered-out frame never sits in a queue: `recv(timeout=0)` returns the next
wanted frame or None when there is none (python-can's software filtering returns None at the
first unwanted frame, see `drivers.bus.open_bus`). `receive_ids` takes exact standard IDs;
`can_filters` has python-can's meaning; an end with both needs a frame to pass both.

Like `sim.ipc_bus`, a harness transport and deliberately outside `drivers/`: the shipped
paths (`wirearm run`, `wirearm sim`) keep python-can's buses from `drivers.bus.open_bus`.
Every end must be shut down; `open_endpoints()` counts those that were not (the test suite
fails a test that leaves one open).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import can

# Every end not yet shut down (held strongly, so a leaked end stays countable).
_open_ends: set[LocalBus] = set()


def open_endpoints() -> int:
    """How many `LocalBus` ends in this process are open (not shut down)."""
    return len(_open_ends)


class LocalHub:
    """One in-process segment; `endpoint()` attaches an end. `clock` stamps the frames
    (default `time.time`, as python-can's virtual bus)."""

    def __init__(self, channel: str = "local", clock: Callable[[], float] = time.time) -> None:
        self.channel = channel
        self.clock = clock
        self._ends: tuple[LocalBus, ...] = ()

    def endpoint(self, receive_ids: Iterable[int] | None = None, *,
                 can_filters: can.typechecking.CanFilters | None = None,
                 receive_own_messages: bool = False) -> LocalBus:
        """A new end: with `receive_ids` only those standard IDs (empty: send only)."""
        return LocalBus(self, receive_ids=receive_ids, can_filters=can_filters,
                        receive_own_messages=receive_own_messages)

    @property
    def ends(self) -> tuple[LocalBus, ...]:
        """The open ends, in the order they were attached."""
        return self._ends

    def _attach(self, bus: LocalBus) -> None:
        self._ends = (*self._ends, bus)

    def _detach(self, bus: LocalBus) -> None:
        self._ends = tuple(end for end in self._ends if end is not bus)

    def _deliver(self, sender: LocalBus, msg: can.Message) -> None:
        timestamp = self.clock()
        for end in self._ends:
            if end is sender and not end.receive_own_messages:
                continue
            if end.wants(msg):
                end._arrive(can.Message(
                    timestamp=timestamp, arbitration_id=msg.arbitration_id,
                    is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                    is_error_frame=msg.is_error_frame, channel=self.channel, dlc=msg.dlc,
                    data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=end is not sender,
                    bitrate_switch=msg.bitrate_switch,
                    error_state_indicator=msg.error_state_indicator))


class LocalBus(can.BusABC):
    """One end of a `LocalHub` (see the module). Unbounded receive queue; `send` never
    blocks. Thread-safe enough for one sender thread and one receiver per end."""

    def __init__(self, hub: LocalHub, *, receive_ids: Iterable[int] | None = None,
                 can_filters: can.typechecking.CanFilters | None = None,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.hub = hub
        self.channel_info = f"in-process hub {hub.channel!r}"
        self.receive_own_messages = receive_own_messages
        self._receive_ids = None if receive_ids is None else frozenset(receive_ids)
        self._queue: deque[can.Message] = deque()
        self._arrived = threading.Condition()
        self._waiting = False
        super().__init__(channel=hub.channel, can_filters=can_filters, **kwargs)
        hub._attach(self)
        _open_ends.add(self)

    def wants(self, msg: can.Message) -> bool:
        """Whether this end's receive IDs and filters take `msg`."""
        ids = self._receive_ids
        if ids is not None and (msg.is_extended_id or msg.arbitration_id not in ids):
            return False
        return self._filters is None or self._matches_filters(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Hand `msg` to every other end that wants it (a copy each); never blocks."""
        if self._is_shutdown:
            raise can.CanOperationError("cannot send on a shut-down LocalBus")
        self.hub._deliver(self, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, or None once `timeout` s pass without one (0: do not wait,
        None: wait for ever)."""
        queue = self._queue
        if queue:
            return queue.popleft()
        if self._is_shutdown:
            raise can.CanOperationError("cannot receive on a shut-down LocalBus")
        if timeout is not None and timeout <= 0.0:
            return None
        return self._wait(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def _arrive(self, msg: can.Message) -> None:
        self._queue.append(msg)
        if self._waiting:
            with self._arrived:
                self._arrived.notify_all()

    def _wait(self, timeout: float | None) -> can.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._arrived:
            self._waiting = True
            try:
                while not self._queue:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0.0:
                        return None
                    self._arrived.wait(remaining)
            finally:
                self._waiting = False
        return self._queue.popleft()

    @property
    def pending(self) -> int:
        """Frames waiting in this end's queue."""
        return len(self._queue)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.hub._detach(self)
        self._queue.clear()
        _open_ends.discard(self)
