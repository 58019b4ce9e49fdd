"""The lock-step harness's in-process bus: copies, filters, non-blocking receive, shutdown."""

from __future__ import annotations

import threading

import can
import pytest

from sim.local_bus import LocalHub, open_endpoints


def _frame(frame_id: int, data: bytes = b"\x01\x02", *, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=extended, data=data)


def test_every_other_end_gets_its_own_copy_stamped_by_the_hub_clock():
    hub = LocalHub("test", clock=lambda: 12.5)
    with hub.endpoint() as sender, hub.endpoint() as first, hub.endpoint() as second:
        sent = _frame(0x123)
        sender.send(sent)
        sent.data[0] = 0xFF  # the sender reusing its frame changes nothing received
        got = [first.recv(timeout=0.0), second.recv(timeout=0.0)]
        assert sender.recv(timeout=0.0) is None  # no own messages by default
    received = [msg for msg in got if msg is not None]
    assert len(received) == 2
    for msg in received:
        assert msg is not sent
        assert msg.arbitration_id == 0x123 and bytes(msg.data) == b"\x01\x02"
        assert msg.timestamp == 12.5 and msg.channel == "test" and msg.is_rx
    assert received[0] is not received[1] and received[0].data is not received[1].data


def test_receive_ids_take_only_those_standard_ids_and_empty_means_send_only():
    hub = LocalHub()
    with hub.endpoint() as sender, hub.endpoint(receive_ids=[0x10, 0x11]) as picky, \
            hub.endpoint(receive_ids=()) as pendant:
        for frame in (_frame(0x10), _frame(0x20), _frame(0x11, extended=True), _frame(0x11)):
            sender.send(frame)
        # The unwanted frames were never queued: a non-blocking drain gets every wanted one.
        assert [m.arbitration_id for m in iter(lambda: picky.recv(0.0), None)] == [0x10, 0x11]
        assert pendant.pending == 0
        pendant.send(_frame(0x30))
        assert sender.recv(0.0) is not None and picky.recv(0.0) is None


def test_python_can_filters_apply_as_on_other_interfaces():
    hub = LocalHub()
    masked: can.typechecking.CanFilters = [{"can_id": 0x100, "can_mask": 0x700}]
    with hub.endpoint() as sender, hub.endpoint(can_filters=masked) as filtered:
        for frame_id in (0x0FF, 0x100, 0x1AB, 0x200):
            sender.send(_frame(frame_id))
        assert [m.arbitration_id for m in iter(lambda: filtered.recv(0.0), None)] == [
            0x100, 0x1AB]


def test_own_messages_when_asked_are_marked_as_transmitted():
    hub = LocalHub()
    with hub.endpoint(receive_own_messages=True) as loop_back:
        loop_back.send(_frame(0x42))
        echo = loop_back.recv(0.0)
    assert echo is not None and echo.arbitration_id == 0x42 and not echo.is_rx


def test_recv_with_a_timeout_waits_for_a_frame_from_another_thread():
    hub = LocalHub()
    with hub.endpoint() as sender, hub.endpoint() as receiver:
        assert receiver.recv(timeout=0.01) is None
        timer = threading.Timer(0.05, lambda: sender.send(_frame(0x7)))
        timer.start()
        try:
            msg = receiver.recv(timeout=5.0)
        finally:
            timer.join()
    assert msg is not None and msg.arbitration_id == 0x7


def test_a_shut_down_end_leaves_the_hub_and_refuses_to_send():
    hub = LocalHub()
    before = open_endpoints()
    sender, receiver = hub.endpoint(), hub.endpoint()
    assert open_endpoints() == before + 2 and list(hub.ends) == [sender, receiver]
    receiver.shutdown()
    receiver.shutdown()  # twice is harmless, as for python-can buses
    sender.send(_frame(0x1))  # nobody listening: not an error
    assert list(hub.ends) == [sender]
    sender.shutdown()
    with pytest.raises(can.CanOperationError):
        sender.send(_frame(0x1))
    assert open_endpoints() == before


def test_the_lockstep_harness_filters_the_plant_end_stamps_sim_time_and_closes_every_end():
    from sim.config import load_sim_config
    from sim.lockstep import LockstepBus
    from sim.plant import Plant
    from tests.conftest import REPO

    before = open_endpoints()
    with LockstepBus(Plant(load_sim_config(REPO / "configs" / "sim.yaml"))) as sim:
        listener = sim.open_endpoint()
        sim.controller_bus.send(_frame(0x7F0))  # no plant device listens to it
        assert sim._plant_bus.pending == 0 and listener.pending == 1
        sim.advance_to(0.003)
        frames = sim.drain_controller()
        ids = sim.plant.ids
        assert {m.arbitration_id for m in frames} >= {*ids.drive_status, *ids.tension}
        assert {round(m.timestamp, 9) for m in frames} <= {0.001, 0.002, 0.003}
        assert open_endpoints() == before + 3
    assert open_endpoints() == before
