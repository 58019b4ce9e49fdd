"""A simulated device served on a python-can virtual bus from a thread, for third-party
clients (canopen's BaseNode402, a cantools DBC client) that block on the wall clock.

The device's time is the wall clock since the start (so a 10 ms heartbeat is 10 ms to the
client); nothing asserts on it. Every access to the device from the test goes through `call`,
under the same lock as the serving loop.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

import can

from drivers.bus import open_bus
from drivers.config import InterfaceConfig
from sim.devices import SimDrive

T = TypeVar("T")
_channels = itertools.count()
SERVE_PERIOD_S = 0.0005


class ServedDevice(Protocol):
    def handle(self, msg: can.Message, now_s: float) -> bool: ...

    def advance(self, now_s: float) -> None: ...

    def outgoing(self, now_s: float) -> list[can.Message]: ...

    def status_frames(self, now_s: float) -> list[can.Message]: ...


class DeviceServer:
    """Serves `device` (in front of `motor`) on a fresh virtual channel; `client_bus` is the
    other end. A context manager: the thread stops and both buses close on exit."""

    def __init__(self, device: ServedDevice, motor: SimDrive, *,
                 status_period_s: float = 0.0) -> None:
        self.device, self.motor = device, motor
        name = f"wirearm-emulation-{next(_channels)}"
        interface = InterfaceConfig(interface="virtual", channel=name)
        self._device_bus = open_bus(interface)
        self.client_bus = open_bus(interface)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._status_period_s = status_period_s
        self._start = time.monotonic()
        self._last_s = 0.0
        self._next_status_s = 0.0
        self.errors: list[BaseException] = []
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)

    def now_s(self) -> float:
        return time.monotonic() - self._start

    def call(self, action: Callable[[], T]) -> T:
        with self._lock:
            return action()

    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self._device_bus.recv(timeout=SERVE_PERIOD_S)
                with self._lock:
                    self._step(msg)
        except BaseException as err:  # reported by __exit__: the device must never raise
            self.errors.append(err)

    def _step(self, msg: can.Message | None) -> None:
        now_s = self.now_s()
        if msg is not None:
            self.device.handle(msg, now_s)
        if now_s > self._last_s:
            self.motor.advance(now_s - self._last_s, now_s)
            self._last_s = now_s
        self.device.advance(now_s)
        frames = self.device.outgoing(now_s)
        if self._status_period_s and now_s >= self._next_status_s:
            self._next_status_s = now_s + self._status_period_s
            frames.extend(self.device.status_frames(now_s))
        for frame in frames:
            self._device_bus.send(frame)

    def __enter__(self) -> DeviceServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.client_bus.shutdown()
        self._device_bus.shutdown()
        if self.errors:
            raise AssertionError(f"the served device raised: {self.errors[0]!r}")


def wait_until(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Poll `condition` until it holds (generous timeout: the machine is shared)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.002)
    return condition()
