"""Error frames and a full transmit queue (ENOBUFS) on real SocketCAN.

vcan has no qdisc of its own (``noqueue``) and hands every frame straight back, so its transmit
queue can never fill by itself. A real controller's does when it cannot get frames onto the bus
(no other node acknowledges, bus-off): frames wait in the interface's qdisc (txqueuelen 10 on
most CAN drivers), and once it is full ``write()`` fails with ENOBUFS. The ``plug`` qdisc holds
frames the same way, so a scratch vcan interface with ``plug`` reproduces that path exactly: the
kernel's ``can_send()`` turns the qdisc's drop into ENOBUFS, which python-can raises as
``can.CanOperationError``.
"""

from __future__ import annotations

import errno
import subprocess

import can
import pytest

from tests.vcan.conftest import BusFactory
from tests.vcan.helpers import recv_all

#: CAN_ERR_CRTL: controller problems; data[1] CAN_ERR_CRTL_RX_WARNING (linux/can/error.h).
CAN_ERR_CRTL = 0x004
CAN_ERR_CRTL_RX_WARNING = 0x04
#: A classic CAN frame is 16 bytes in the qdisc: a plug limit of 64 bytes holds four of them.
PLUG_LIMIT_BYTES = 64
PLUG_HOLDS = 4


def error_frame() -> can.Message:
    return can.Message(
        arbitration_id=CAN_ERR_CRTL,
        is_error_frame=True,
        data=[0, CAN_ERR_CRTL_RX_WARNING, 0, 0, 0, 0, 0, 0],
    )


def test_error_frames_reach_readers_that_ask_for_them(open_bus: BusFactory) -> None:
    """python-can subscribes to all error classes (CAN_RAW_ERR_FILTER) unless told not to."""
    listening = open_bus(can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])
    ignoring = open_bus(ignore_rx_error_frames=True)
    open_bus().send(error_frame())

    got = recv_all(listening, count=1, timeout=30)
    assert len(got) == 1
    assert got[0].is_error_frame
    assert got[0].arbitration_id == CAN_ERR_CRTL
    assert got[0].data[1] == CAN_ERR_CRTL_RX_WARNING
    assert recv_all(ignoring, count=1, timeout=3) == []


def tc(*args: str) -> None:
    subprocess.run(["tc", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def plugged(scratch_vcan: str) -> str:
    """A vcan interface whose queue holds PLUG_HOLDS frames and sends none: a stuck controller."""
    tc("qdisc", "add", "dev", scratch_vcan, "root", "plug", "limit", str(PLUG_LIMIT_BYTES))
    return scratch_vcan


def test_full_transmit_queue_raises_enobufs(open_bus: BusFactory, plugged: str) -> None:
    writer = open_bus(plugged)
    for i in range(PLUG_HOLDS):
        writer.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False))
    with pytest.raises(can.CanOperationError) as raised:
        writer.send(can.Message(arbitration_id=0x1FF, is_extended_id=False))
    assert raised.value.error_code == errno.ENOBUFS
    # A timeout does not help: the socket is writable, the queue behind it is what is full.
    with pytest.raises(can.CanOperationError):
        writer.send(can.Message(arbitration_id=0x1FF, is_extended_id=False), timeout=1.0)


def test_refused_frames_are_lost_and_sending_resumes_when_the_queue_drains(
    open_bus: BusFactory, plugged: str
) -> None:
    """Readers on the same host see the frames the queue accepted and never the refused one.
    (vcan loads with ``echo=0``, so the CAN core loops each frame back to local sockets as soon
    as the qdisc accepts it, not when it leaves: a real driver with IFF_ECHO does so later.)"""
    reader = open_bus(plugged)
    writer = open_bus(plugged)
    for i in range(PLUG_HOLDS):
        writer.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        writer.send(can.Message(arbitration_id=0x1FF, is_extended_id=False))
    got = recv_all(reader, count=PLUG_HOLDS + 1, timeout=30, idle=3)
    assert [m.arbitration_id for m in got] == [0x100 + i for i in range(PLUG_HOLDS)]

    tc("qdisc", "change", "dev", plugged, "root", "plug", "release_indefinite")
    writer.send(can.Message(arbitration_id=0x1FF, is_extended_id=False), timeout=10)
    assert [m.arbitration_id for m in recv_all(reader, count=1, timeout=30)] == [0x1FF]
