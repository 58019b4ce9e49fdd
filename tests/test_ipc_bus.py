"""The inter-process CAN transport of the benchmarks: exact round trips, timeouts, two processes."""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Iterator
from multiprocessing.connection import Connection

import can
import pytest

from sim.ipc_bus import IpcBus, decode_frame, encode_frame

FRAMES = [
    can.Message(arbitration_id=0x020, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x1FFFFFFF, data=b"\xde\xad\xbe\xef", is_extended_id=True),
    can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=6, is_extended_id=False),
    can.Message(arbitration_id=0x18FF00AA, is_remote_frame=True, dlc=8, is_extended_id=True),
    can.Message(arbitration_id=0x00000044, is_error_frame=True, is_extended_id=True,
                data=bytes([0, 0x10, 0, 0, 0, 0, 0, 0])),
    can.Message(arbitration_id=0x555, is_fd=True, bitrate_switch=True,
                error_state_indicator=True, data=bytes(range(64)), is_extended_id=False),
]


@pytest.fixture
def link() -> Iterator[tuple[IpcBus, IpcBus]]:
    first, second = IpcBus.pair()
    yield first, second
    first.shutdown()
    second.shutdown()


def _same_frame(received: can.Message, sent: can.Message) -> None:
    assert received.arbitration_id == sent.arbitration_id
    assert received.is_extended_id == sent.is_extended_id
    assert received.is_remote_frame == sent.is_remote_frame
    assert received.is_error_frame == sent.is_error_frame
    assert received.is_fd == sent.is_fd
    assert received.bitrate_switch == sent.bitrate_switch
    assert received.error_state_indicator == sent.error_state_indicator
    assert received.dlc == sent.dlc
    assert bytes(received.data) == bytes(sent.data)


@pytest.mark.parametrize("frame", FRAMES, ids=lambda f: f"0x{f.arbitration_id:x}")
def test_every_frame_kind_round_trips_exactly(link: tuple[IpcBus, IpcBus],
                                              frame: can.Message) -> None:
    sender, receiver = link
    sender.send(frame)
    received = receiver.recv(timeout=1.0)
    assert received is not None
    _same_frame(received, frame)
    assert received.is_rx and received.channel == "ipc"


def test_datagram_layout_is_the_documented_header_then_data() -> None:
    assert encode_frame(FRAMES[2]) == bytes.fromhex("ffffff1f0104") + b"\xde\xad\xbe\xef"
    assert encode_frame(FRAMES[3]) == bytes.fromhex("230100000206")
    _same_frame(decode_frame(encode_frame(FRAMES[6]), 0.0, "x"), FRAMES[6])


def test_frames_keep_their_order_and_both_directions_work(link: tuple[IpcBus, IpcBus]) -> None:
    first, second = link
    for index in range(100):
        first.send(can.Message(arbitration_id=index, data=[index], is_extended_id=False))
    second.send(can.Message(arbitration_id=0x70, data=b"\x01", is_extended_id=False))
    ids = [msg.arbitration_id for _ in range(100) if (msg := second.recv(0.5)) is not None]
    assert ids == list(range(100))
    back = first.recv(0.5)
    assert back is not None and back.arbitration_id == 0x70


def test_receive_returns_none_when_nothing_arrives_and_the_frame_when_one_does(
        link: tuple[IpcBus, IpcBus]) -> None:
    # Behaviour only: how long a timeout takes on this shared machine is not a unit test's
    # business (a 50-200 ms VM stall would break any window).
    sender, receiver = link
    assert receiver.recv(timeout=0.0) is None
    assert receiver.recv(timeout=0.02) is None
    late = threading.Timer(0.05, sender.send, args=(FRAMES[0],))
    late.start()
    try:
        received = receiver.recv(timeout=30.0)  # waits for the frame sent while it waits
    finally:
        late.join()
    assert received is not None and received.arbitration_id == FRAMES[0].arbitration_id
    sender.send(FRAMES[1])
    assert receiver.recv(timeout=0.0) is not None


def test_a_read_that_does_not_wait_still_applies_software_filters(
        link: tuple[IpcBus, IpcBus]) -> None:
    # recv(timeout=0) reads the socket directly only where no filter is set; with one, the
    # base class's filter test runs as before: a filtered-out frame is never returned (and,
    # as python-can does with no time left, that read gives None; the next one the frame).
    sender, receiver = link
    receiver.set_filters([{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])
    sender.send(FRAMES[0])  # 0x020: filtered out
    sender.send(FRAMES[1])  # 0x7FF: kept
    received = [receiver.recv(timeout=0.0) for _ in range(3)]
    assert [msg.arbitration_id for msg in received if msg is not None] == [0x7FF]
    receiver.set_filters(None)
    sender.send(FRAMES[0])
    direct = receiver.recv(timeout=0.0)
    assert direct is not None and direct.arbitration_id == 0x020


def _fill(sender: IpcBus) -> int:
    sent = 0
    with pytest.raises(can.CanOperationError, match="Transmit buffer full"):
        while sent < 1_000_000:
            sender.send(FRAMES[0], timeout=0.0)
            sent += 1
    return sent


def test_a_full_buffer_raises_a_transmit_buffer_full_error(link: tuple[IpcBus, IpcBus]) -> None:
    sender, receiver = link
    assert _fill(sender) > 10  # the socket buffer holds a good number of frames before it is full
    with pytest.raises(can.CanOperationError, match="Transmit buffer full"):
        sender.send(FRAMES[0], timeout=0.02)  # waited, and still no room
    assert receiver.recv(timeout=0.0) is not None  # reading makes room again
    sender.send(FRAMES[0], timeout=0.0)


def test_a_send_with_a_timeout_waits_for_room(link: tuple[IpcBus, IpcBus]) -> None:
    sender, receiver = link
    sent = _fill(sender)
    reader = threading.Timer(0.05, lambda: [receiver.recv(timeout=0.0) for _ in range(5)])
    reader.start()
    try:
        sender.send(FRAMES[2], timeout=10.0)  # blocks until the reader has made room
    finally:
        reader.join()
    received = [receiver.recv(timeout=0.0) for _ in range(sent - 5 + 1)]
    assert all(msg is not None for msg in received)
    last = received[-1]
    assert last is not None and last.arbitration_id == FRAMES[2].arbitration_id


def test_a_closed_peer_is_an_operation_error(link: tuple[IpcBus, IpcBus]) -> None:
    first, second = link
    second.shutdown()
    with pytest.raises(can.CanOperationError):
        first.send(FRAMES[0])
    with pytest.raises(can.CanOperationError, match="closed"):
        first.recv(timeout=0.1)


def test_bad_frames_are_refused_before_sending(link: tuple[IpcBus, IpcBus]) -> None:
    sender, _ = link
    with pytest.raises(ValueError, match="29 bits"):
        sender.send(can.Message(arbitration_id=0x20000000, check=False))


def _echo(bus: IpcBus, parent_end: IpcBus, count: int) -> None:
    parent_end.shutdown()
    for _ in range(count):
        msg = bus.recv(timeout=5.0)
        assert msg is not None
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                             is_extended_id=msg.is_extended_id), timeout=1.0)
    bus.shutdown()


def _plant_tick(bus: IpcBus, parent_end: IpcBus, result: Connection) -> None:
    """A child running the real-time plant runner on its end for a short while."""
    from sim.plant import Plant
    from sim.realtime import run_realtime
    from tests.test_sim_support import quiet_config

    parent_end.shutdown()
    stats = run_realtime(Plant(quiet_config()), bus, duration_s=0.2)
    result.send((stats.ticks, stats.missed_ticks, stats.frames_out, stats.send_errors))
    bus.shutdown()


def test_frames_cross_a_process_boundary(link: tuple[IpcBus, IpcBus]) -> None:
    here, there = link
    child = multiprocessing.get_context("fork").Process(target=_echo, args=(there, here, 20))
    child.start()
    try:
        for index in range(20):
            here.send(can.Message(arbitration_id=0x100 + 2 * index, data=[index] * 3,
                                  is_extended_id=False))
            echo = here.recv(timeout=5.0)
            assert echo is not None
            assert echo.arbitration_id == 0x101 + 2 * index
            assert bytes(echo.data) == bytes([index] * 3)
    finally:
        child.join(timeout=10.0)
    assert child.exitcode == 0


def test_the_realtime_plant_serves_another_process(link: tuple[IpcBus, IpcBus]) -> None:
    here, there = link
    receive, send = multiprocessing.get_context("fork").Pipe(duplex=False)
    child = multiprocessing.get_context("fork").Process(target=_plant_tick,
                                                         args=(there, here, send))
    child.start()
    there.shutdown()  # the parent's copy: the child's close is then the end of the link
    received = 0
    try:
        while True:
            try:
                msg = here.recv(timeout=5.0)
            except can.CanOperationError:
                break  # the child closed its end: every frame it sent came before that
            assert msg is not None, "the plant went silent"
            received += 1
        ticks, missed_ticks, frames_out, send_errors = receive.recv()
    finally:
        child.join(timeout=10.0)
    assert child.exitcode == 0
    # How many of the 200 ticks ran is the machine's business (tests/test_sim_realtime.py
    # counts them on a fake clock); here: every frame the plant sent crossed the link.
    assert ticks + missed_ticks > 0 and send_errors == 0
    assert received == frames_out > 0
