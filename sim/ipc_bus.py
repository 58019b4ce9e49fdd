"""An inter-process CAN transport for benchmarks and tests: `IpcBus.pair()`.

    controller_bus, plant_bus = IpcBus.pair()
    child = multiprocessing.get_context("fork").Process(target=serve, args=(plant_bus, ...))
    child.start()
    plant_bus.shutdown()          # the parent's copy of the child's end
    ... Executive(controller_bus, ...) ...

python-can's `virtual` interface is in-process only, and a machine without kernel CAN has no
vcan0, so putting the simulated plant in another process needs a transport of its own. This is
one: the two ends of an `AF_UNIX`/`SOCK_SEQPACKET` socket pair, inherited across `fork`. Each
datagram is one frame, a `<IBB` header (arbitration id, flags, dlc) followed by the data bytes;
SEQPACKET keeps frame boundaries and order and never drops, so a full socket buffer is a full
transmit queue: `send` raises `can.CanOperationError` ("Transmit buffer full") once its timeout
has passed, the way python-can interfaces report one. Receive stamps the local monotonic time.

Not a real bus, and deliberately outside `drivers/`: the project's rule that one factory
(`drivers.bus.open_bus`) builds buses is about the buses a robot talks on. This is a harness
transport, like a test fake: a benchmark or a test constructs it and hands it in through the
constructor, as it would a virtual bus. It is a point-to-point link (no bus arbitration, no
error frames of its own, no bitrate): what each end sends, the other end receives.
"""

from __future__ import annotations

import errno
import select
import socket
import struct
import time
from enum import IntFlag
from typing import Any

import can

HEADER = struct.Struct("<IBB")  # arbitration id, flags, dlc
MAX_DATA = 64                   # CAN FD
MAX_DATAGRAM = HEADER.size + MAX_DATA
MAX_ARBITRATION_ID = 0x1FFFFFFF
SEND_POLL_S = 0.001             # a blocked send retries this often


class FrameFlags(IntFlag):
    """The flag bits of a datagram (plain ints on the hot path: enum arithmetic is slow)."""

    EXTENDED = 0x01
    REMOTE = 0x02
    ERROR = 0x04
    FD = 0x08
    BRS = 0x10
    ESI = 0x20


_EXTENDED, _REMOTE, _ERROR = int(FrameFlags.EXTENDED), int(FrameFlags.REMOTE), int(FrameFlags.ERROR)
_FD, _BRS, _ESI = int(FrameFlags.FD), int(FrameFlags.BRS), int(FrameFlags.ESI)


def encode_frame(msg: can.Message) -> bytes:
    """One datagram for `msg`; raises ValueError for a frame no CAN bus could carry."""
    if not 0 <= msg.arbitration_id <= MAX_ARBITRATION_ID:
        raise ValueError(f"arbitration id 0x{msg.arbitration_id:x} is beyond 29 bits")
    if len(msg.data) > MAX_DATA or not 0 <= msg.dlc <= MAX_DATA:
        raise ValueError(f"{len(msg.data)} data bytes / dlc {msg.dlc}: at most {MAX_DATA}")
    flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
             | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0)
             | (_ESI if msg.error_state_indicator else 0))
    return HEADER.pack(msg.arbitration_id, flags, msg.dlc) + msg.data  # bytes + buffer: bytes


def decode_frame(datagram: bytes, timestamp: float, channel: str) -> can.Message:
    """The frame in one datagram (the inverse of `encode_frame`)."""
    if len(datagram) < HEADER.size:
        raise can.CanOperationError(f"IPC datagram of {len(datagram)} bytes has no header")
    arbitration_id, flags, dlc = HEADER.unpack_from(datagram)
    return can.Message(
        timestamp=timestamp, arbitration_id=arbitration_id,
        is_extended_id=bool(flags & _EXTENDED), is_remote_frame=bool(flags & _REMOTE),
        is_error_frame=bool(flags & _ERROR), is_fd=bool(flags & _FD),
        bitrate_switch=bool(flags & _BRS), error_state_indicator=bool(flags & _ESI),
        dlc=dlc, data=datagram[HEADER.size:], channel=channel, is_rx=True,
        check=False)


class IpcBus(can.BusABC):
    """One end of a point-to-point frame link over a SOCK_SEQPACKET socket (see the module)."""

    def __init__(self, sock: socket.socket, channel: str = "ipc", **kwargs: Any) -> None:
        if sock.type != socket.SOCK_SEQPACKET:
            raise ValueError(f"IpcBus needs a SOCK_SEQPACKET socket, got {sock.type!r}")
        sock.setblocking(False)
        self._sock = sock
        self.channel_info = f"IPC socket pair end ({channel})"
        self._channel = channel
        super().__init__(channel=channel, **kwargs)

    @classmethod
    def pair(cls, channel: str = "ipc") -> tuple[IpcBus, IpcBus]:
        """Two connected ends; give one to each process (fork inherits both)."""
        first, second = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        return cls(first, channel), cls(second, channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame; wait up to `timeout` s for buffer space (None: forever, 0: not)."""
        datagram = encode_frame(msg)
        deadline = None  # taken at the first full buffer: a send that fits needs no clock
        while True:
            try:
                self._sock.send(datagram)
                return
            except BlockingIOError as err:
                if timeout is not None and deadline is None:
                    deadline = time.monotonic() + timeout
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0.0:
                    raise can.CanOperationError("Transmit buffer full (IPC socket)",
                                                error_code=errno.ENOBUFS) from err
                # Retried in slices: a unix socket reads as writable only once its buffer is
                # three quarters empty, but a frame fits as soon as one has been read.
                select.select([], [self._sock], [],
                              SEND_POLL_S if remaining is None else min(remaining, SEND_POLL_S))
            except OSError as err:  # the other end is gone (EPIPE), or this one is closed
                raise can.CanOperationError(f"IPC send failed: {err}",
                                            error_code=err.errno) from err

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """`BusABC.recv`; a read that does not wait (`timeout` <= 0, a drain's) with no
        software filters reads the socket directly: the base's retry loop, clock and filter
        test have nothing to do there (and its level-9 "Received" log line is not written)."""
        if timeout is None or timeout > 0.0 or self._filters is not None:
            return super().recv(timeout)
        return self._read_waiting()

    def _read_waiting(self) -> can.Message | None:
        """The next frame if one is waiting, else None; never blocks."""
        try:
            datagram = self._sock.recv(MAX_DATAGRAM)
        except BlockingIOError:
            return None
        except OSError as err:
            raise can.CanOperationError(f"IPC receive failed: {err}",
                                        error_code=err.errno) from err
        if not datagram:  # every frame has a header: an empty read is the peer closing
            raise can.CanOperationError("IPC peer closed the link")
        return decode_frame(datagram, time.monotonic(), self._channel)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            msg = self._read_waiting()
            if msg is not None:
                return msg, False
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0.0:
                return None, False
            readable, _, _ = select.select([self._sock], [], [], remaining)
            if not readable and deadline is not None:
                return None, False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Close this process's descriptor (the other process's copy stays open)."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._sock.close()
