"""Kernel receive filters, receive-queue limits and interface isolation on real SocketCAN."""

from __future__ import annotations

import socket
import struct

import can

from tests.vcan.conftest import BusFactory
from tests.vcan.helpers import recv_all

SOL_CAN_RAW = getattr(socket, "SOL_CAN_RAW", 101)
CAN_RAW_FILTER = getattr(socket, "CAN_RAW_FILTER", 1)
CAN_EFF_FLAG = 0x80000000

#: More frames than an unread CAN_RAW socket keeps (a few hundred with the default rmem).
FLOOD = 3000


def kernel_filters(bus: can.BusABC) -> list[tuple[int, int]]:
    """The (can_id, can_mask) pairs the kernel holds for this socketcan bus's socket."""
    raw = bus.socket.getsockopt(SOL_CAN_RAW, CAN_RAW_FILTER, 8 * 64)  # type: ignore[attr-defined]
    return list(struct.iter_unpack("=II", raw))


def test_filters_are_installed_in_the_kernel(open_bus: BusFactory) -> None:
    bus = open_bus(
        can_filters=[
            {"can_id": 0x120, "can_mask": 0x7F0, "extended": False},
            {"can_id": 0x1ABCDE, "can_mask": 0x1FFFFFFF, "extended": True},
        ]
    )
    assert kernel_filters(bus) == [
        (0x120, 0x7F0 | CAN_EFF_FLAG),
        (0x1ABCDE | CAN_EFF_FLAG, 0x1FFFFFFF | CAN_EFF_FLAG),
    ]


def test_filtered_bus_sees_only_its_ids(open_bus: BusFactory) -> None:
    reader = open_bus(can_filters=[{"can_id": 0x121, "can_mask": 0x7FF, "extended": False}])
    everything = open_bus(can_filters=[{"can_id": 0x120, "can_mask": 0x7F0, "extended": False}])
    writer = open_bus()
    for arbitration_id in (0x120, 0x121, 0x122, 0x121, 0x12F):
        writer.send(can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=[1]))

    wanted = recv_all(reader, count=10, timeout=30, idle=3)
    assert [m.arbitration_id for m in wanted] == [0x121, 0x121]
    seen = recv_all(everything, count=5, timeout=30)
    assert [m.arbitration_id for m in seen] == [0x120, 0x121, 0x122, 0x121, 0x12F]


def test_filter_protects_the_receive_queue_from_other_traffic(open_bus: BusFactory) -> None:
    """Frames a kernel filter rejects never reach the socket: an idle filtered reader still has
    its frame after a flood, while an idle unfiltered reader lost most of the flood silently."""
    filtered = open_bus(can_filters=[{"can_id": 0x3A5, "can_mask": 0x7FF, "extended": False}])
    unfiltered = open_bus(can_filters=[{"can_id": 0x300, "can_mask": 0x700, "extended": False}])
    writer = open_bus()
    for i in range(FLOOD):
        writer.send(can.Message(arbitration_id=0x300 + i % 0x80, is_extended_id=False))
    writer.send(can.Message(arbitration_id=0x3A5, is_extended_id=False, data=b"last"))

    mine = recv_all(filtered, count=1, timeout=30)
    assert [bytes(m.data) for m in mine] == [b"last"]
    kept = recv_all(unfiltered, count=FLOOD + 1, timeout=60, idle=3)
    assert 0 < len(kept) < FLOOD, "an unread socket keeps only part of a flood"
    assert kept[0].arbitration_id == 0x300, "the oldest frames are kept, the newest dropped"


def test_interfaces_are_separate_buses(open_bus: BusFactory, vcan0: str, vcan1: str) -> None:
    on0 = open_bus(vcan0, can_filters=[{"can_id": 0x0B0, "can_mask": 0x7FF, "extended": False}])
    on1 = open_bus(vcan1, can_filters=[{"can_id": 0x0B0, "can_mask": 0x7FF, "extended": False}])
    open_bus(vcan0).send(can.Message(arbitration_id=0x0B0, is_extended_id=False, data=[0]))
    open_bus(vcan1).send(can.Message(arbitration_id=0x0B0, is_extended_id=False, data=[1]))

    assert [bytes(m.data) for m in recv_all(on0, count=2, timeout=30, idle=3)] == [b"\x00"]
    assert [bytes(m.data) for m in recv_all(on1, count=2, timeout=30, idle=3)] == [b"\x01"]


def test_own_frames_come_back_only_when_asked(open_bus: BusFactory) -> None:
    ids = [{"can_id": 0x0C0, "can_mask": 0x7FF, "extended": False}]
    quiet = open_bus(can_filters=ids)
    echoing = open_bus(can_filters=ids, receive_own_messages=True)
    echoing.send(can.Message(arbitration_id=0x0C0, is_extended_id=False, data=[7]))
    quiet.send(can.Message(arbitration_id=0x0C0, is_extended_id=False, data=[8]))

    # python-can's is_rx is False for both: the kernel flags every frame sent from this host
    # (MSG_DONTROUTE), not only this socket's own (MSG_CONFIRM).
    echoed = recv_all(echoing, count=3, timeout=30, idle=3)
    assert [bytes(m.data) for m in echoed] == [b"\x07", b"\x08"]
    heard = recv_all(quiet, count=3, timeout=30, idle=3)
    assert [bytes(m.data) for m in heard] == [b"\x07"]
