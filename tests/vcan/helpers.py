"""Small helpers for the vcan tier's tests."""

from __future__ import annotations

import time

import can


def recv_all(
    bus: can.BusABC, count: int, timeout: float, idle: float | None = None
) -> list[can.Message]:
    """Receive until ``count`` messages, ``timeout`` seconds in all, or (when given) ``idle``
    seconds without a message. Generous timeouts: under TCG everything is 10-40x slower."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(got) < count:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        msg = bus.recv(timeout=left if idle is None else min(left, idle))
        if msg is None:
            if idle is not None:
                break
            continue
        got.append(msg)
    return got
