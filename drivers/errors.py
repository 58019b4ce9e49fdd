"""The drivers package's exceptions: one family, rooted at `DriverError`.

Bad traffic on the bus never raises: it is counted in a health value. These exceptions are for
callers who asked for something impossible (encode an out-of-range value, open a bus that is not
there) and for the pure codec, whose `FrameError` the drivers catch and count.
"""

from __future__ import annotations

from drivers.health import RejectReason


class DriverError(Exception):
    """Base of every error the drivers package raises on purpose."""


class BusOpenError(DriverError):
    """The CAN interface could not be opened (wraps python-can's `CanInitializationError`)."""


class FrameEncodeError(DriverError, ValueError):
    """A value does not fit its frame field; a bad argument, so also a `ValueError`."""


class FrameError(DriverError):
    """A received frame that is not a valid instance of its layout (DLC, CRC, ...)."""

    def __init__(self, reason: RejectReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail
