"""The bus factory, the writer, and the receive path over fake and virtual buses."""

from __future__ import annotations

import errno
import logging
import uuid
from collections.abc import Iterator

import can
import pytest
from can.interfaces.virtual import VirtualBus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import wirearm_codec as codec
from drivers.bus import BusWriter, open_bus
from drivers.config import BusConfig, FrameIds, InterfaceConfig
from drivers.dispatch import BusReader
from drivers.drives.base import MotorDrive
from drivers.drives.registry import make_drives
from drivers.errors import BusOpenError
from drivers.health import HealthState, RejectReason
from drivers.jog import OperatorInput
from drivers.loadcell import LoadCell
from drivers.wirearm_codec import DriveFault, DriveState, DriveStatus, Tension, TensionFlag
from tests.crc_reference import reference_frame_crc

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)


class ScriptedBus(can.BusABC):
    """A bus whose receive queue is a list, and whose send can be told to fail."""

    def __init__(self, frames=(), send_error: can.CanError | None = None,
                 recv_error: can.CanError | None = None) -> None:
        super().__init__(channel="scripted")
        self.pending = list(frames)
        self.sent: list[can.Message] = []
        self.send_error = send_error
        self.recv_error = recv_error
        self._bus_state = can.BusState.ACTIVE

    def _recv_internal(self, timeout):
        if self.recv_error is not None:
            error, self.recv_error = self.recv_error, None
            raise error
        return (self.pending.pop(0) if self.pending else None), False

    def send(self, msg, timeout=None):
        if self.send_error is not None:
            raise self.send_error
        self.sent.append(msg)

    @property
    def state(self) -> can.BusState:
        return self._bus_state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._bus_state = new_state


def controller_receivers() -> tuple[list[MotorDrive], list[LoadCell], OperatorInput]:
    return (make_drives(CONFIG), [LoadCell.from_config(CONFIG, i) for i in range(2)],
            OperatorInput.from_config(CONFIG))


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def bus_pair(channel) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(controller side with the controller's filters, plant side) on a fresh virtual channel."""
    config = InterfaceConfig(interface="virtual", channel=channel)
    controller = open_bus(config, receive_ids=IDS.controller_receive_ids())
    plant = open_bus(config)
    yield controller, plant
    controller.shutdown()
    plant.shutdown()


def test_open_bus_virtual_is_the_default_and_ignores_user_config(channel, monkeypatch):
    # A ~/.canrc or CAN_INTERFACE in the environment must not change the bus (ignore_config).
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    bus = open_bus(InterfaceConfig(channel=channel))
    try:
        assert isinstance(bus, VirtualBus)
    finally:
        bus.shutdown()


@pytest.mark.parametrize("interface", ["no-such-interface", "socketcan"])
def test_unopenable_bus_raises_bus_open_error_from_the_vendor_error(interface):
    # No kernel CAN here: socketcan on a missing device fails like an unknown interface name.
    with pytest.raises(BusOpenError, match=interface) as info:
        open_bus(InterfaceConfig(interface=interface, channel="nonexistent-can9"))
    assert info.value.__cause__ is not None


def test_end_to_end_plant_frames_reach_the_drivers_over_the_virtual_bus(bus_pair):
    controller, plant = bus_pair
    drives = make_drives(CONFIG)
    cell = LoadCell.from_config(CONFIG, 0)
    reader = BusReader(controller, [*drives, cell])
    plant.send(codec.encode_drive_status(
        IDS.drive_status[1], DriveStatus(1.25, 0.0, DriveState.ENABLED, DriveFault.NONE, 0, 0)))
    plant.send(codec.encode_tension(IDS.tension[0], Tension(4.0, TensionFlag.NONE, 0)))
    plant.send(codec.encode_drive_command(IDS.drive_command[0], codec.DriveCommand(
        0.0, 0.0, codec.DriveControl.ENABLE, 0)))  # not for the controller: counted, unused
    assert reader.drain(now=5.0) == 3
    reading = drives[1].status()
    assert reading is not None and reading.position_rad == 1.25 and reading.received_s == 5.0
    tension = cell.reading()
    assert tension is not None and tension.tension_n == 4.0
    assert reader.health().rejected == {RejectReason.UNKNOWN_ID: 1}


def test_commands_of_a_cycle_go_out_in_one_call(bus_pair):
    controller, plant = bus_pair
    drives = make_drives(CONFIG)
    writer = BusWriter(controller)
    frames = [f for d in drives for f in d.command_frames(0.2, 0.0, True, 0.0)]
    assert writer.send_all(frames, now=0.0) == 2
    received = [plant.recv(timeout=1.0) for _ in range(2)]
    assert [m.arbitration_id for m in received if m] == [0x021, 0x022]
    assert codec.decode_drive_command(received[0]).position_rad == pytest.approx(0.2)


@pytest.mark.parametrize(("error", "reason"), [
    (can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS),
     RejectReason.TX_QUEUE_FULL),
    (can.CanOperationError("Transmit buffer full"), RejectReason.TX_QUEUE_FULL),
    (can.CanOperationError("Network is down", errno.ENETDOWN), RejectReason.TX_ERROR),
])
def test_failed_send_is_counted_never_raised(error, reason):
    bus = ScriptedBus(send_error=error)
    writer = BusWriter(bus)
    frames = [f for d in make_drives(CONFIG) for f in d.command_frames(0.0, 0.0, True, 0.0)]
    assert writer.send_all(frames, now=0.0) == 0
    assert writer.rejections.counts() == {reason: 2}
    bus.shutdown()


def test_bad_traffic_is_counted_by_reason_at_the_bus_level():
    frames = [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00"),
        can.Message(arbitration_id=IDS.tension[0], is_extended_id=True, data=b"\x00" * 6),
        can.Message(arbitration_id=IDS.tension[0], is_extended_id=False, is_remote_frame=True,
                    dlc=6),
        can.Message(arbitration_id=IDS.tension[0], is_extended_id=False, is_fd=True,
                    data=b"\x00" * 12),
        can.Message(is_error_frame=True, arbitration_id=0x004, data=b"\x00\x10" + b"\x00" * 6),
        can.Message(is_error_frame=True, arbitration_id=0x040, data=b"\x00" * 8),
    ]
    bus = ScriptedBus(frames)
    drives, cells, operator = controller_receivers()
    reader = BusReader(bus, [*drives, *cells, operator])
    assert reader.drain(0.0) == len(frames)
    health = reader.health()
    assert health.rejected == {
        RejectReason.UNKNOWN_ID: 1, RejectReason.EXTENDED_ID: 1, RejectReason.REMOTE_FRAME: 1,
        RejectReason.FD_FRAME: 1, RejectReason.ERROR_FRAME: 2, RejectReason.ERROR_PASSIVE: 1,
        RejectReason.BUS_OFF: 1}
    assert health.state is HealthState.FAULTED and health.detail == "bus off"
    reader.dispatch(can.Message(is_error_frame=True, arbitration_id=0x100, dlc=8), 0.1)
    assert reader.health().state is HealthState.FRESH  # the controller restarted
    bus.shutdown()


def test_bus_state_from_the_interface_is_reported_once_per_transition():
    bus = ScriptedBus()
    reader = BusReader(bus, [])
    bus.state = can.BusState.ERROR
    reader.drain(0.0)
    reader.drain(0.1)
    assert reader.rejections.counts() == {RejectReason.BUS_OFF: 1}
    assert reader.health().state is HealthState.FAULTED
    bus.shutdown()


def test_receive_error_is_counted_and_the_drain_ends():
    bus = ScriptedBus([can.Message(arbitration_id=0x123)],
                      recv_error=can.CanOperationError("device gone"))
    reader = BusReader(bus, [])
    assert reader.drain(0.0) == 0
    assert reader.rejections.counts() == {RejectReason.RX_ERROR: 1}
    assert reader.drain(0.1) == 1  # the next cycle carries on
    bus.shutdown()


def test_drain_is_bounded_so_a_flood_cannot_hold_the_loop():
    bus = ScriptedBus([can.Message(arbitration_id=0x123, is_extended_id=False)] * 50)
    reader = BusReader(bus, [], max_frames=20)
    assert [reader.drain(0.0), reader.drain(0.0), reader.drain(0.0)] == [20, 20, 10]
    bus.shutdown()


def test_rejections_are_logged_once_per_interval_with_the_frame(caplog):
    bus = ScriptedBus()
    reader = BusReader(bus, [], log_interval_s=1.0)
    with caplog.at_level(logging.WARNING, logger="drivers"):
        for step in range(100):  # 1.5 s of cycles, one bad frame per cycle
            bus.pending.append(can.Message(arbitration_id=0x123, is_extended_id=False,
                                           data=b"\xab"))
            reader.drain(now=step * 0.015)
    lines = [r.getMessage() for r in caplog.records if "unknown_id" in r.getMessage()]
    assert len(lines) == 2
    assert "123" in lines[0] and lines[0].endswith("ab")  # the frame itself is logged
    assert "x67" in lines[1]  # the second line reports the 67 frames since the first
    assert reader.rejections.count(RejectReason.UNKNOWN_ID) == 100
    bus.shutdown()


def test_two_receivers_for_one_id_is_a_programming_error():
    bus = ScriptedBus()
    with pytest.raises(ValueError, match="0x041"):
        BusReader(bus, [LoadCell.from_config(CONFIG, 0), LoadCell.from_config(CONFIG, 0)])
    bus.shutdown()


any_frame = st.builds(
    lambda frame_id, data, ext, remote, err, fd: can.Message(
        arbitration_id=frame_id if not err else frame_id & 0x1FF, data=data,
        is_extended_id=ext, is_remote_frame=remote and not err and not fd,
        is_error_frame=err, is_fd=fd),
    frame_id=st.one_of(st.sampled_from(list(IDS.named_ids().values())), st.integers(0, 0x7FF)),
    data=st.binary(max_size=8), ext=st.booleans(), remote=st.booleans(),
    err=st.booleans(), fd=st.booleans())


@settings(max_examples=300, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(frames=st.lists(any_frame, max_size=30))
def test_arbitrary_frames_never_crash_and_never_become_measurements(frames):
    drives, cells, operator = controller_receivers()
    receivers: list[MotorDrive | LoadCell | OperatorInput] = [*drives, *cells, operator]
    bus = ScriptedBus(frames)
    reader = BusReader(bus, receivers)
    try:
        assert reader.drain(0.0) == len(frames)
    finally:
        bus.shutdown()
    used = sum(r.health(0.0).accepted for r in receivers)
    rejected = (reader.health().rejected_total - reader.rejections.count(RejectReason.BUS_OFF)
                - reader.rejections.count(RejectReason.ERROR_PASSIVE)
                + sum(r.health(0.0).rejected_total for r in receivers))
    assert used + rejected == len(frames)  # every frame is either used or counted
    for drive in drives:
        reading = drive.status()
        assert reading is None or abs(reading.position_rad) <= 1000.0
    for cell in cells:
        tension = cell.reading()
        assert tension is None or -5.0 <= tension.tension_n <= 200.0
    assert abs(operator.jog(0.0).tip_angle_rate_rad_s) <= 2.0


def _tension_payload(raw_tension: int, flags: int, counter: int) -> bytes:
    """The Tension frame's five payload bytes, built by hand from docs/bus.md's layout
    (int32 at 10 uN, then 4 flag bits and a 4-bit counter), not with the codec."""
    word = (raw_tension & 0xFFFFFFFF) | flags << 32 | counter << 36
    return word.to_bytes(5, "little")


@settings(max_examples=200, derandomize=True)
@given(raw_tension=st.integers(-500_000, 20_000_000),  # -5 .. 200 N: plausible
       flags=st.integers(0, 3), counter=st.integers(0, 15),
       corruption=st.one_of(st.none(), st.tuples(st.integers(0, 5), st.integers(1, 255))))
def test_random_payloads_on_a_protected_id_pass_only_with_a_matching_crc(
        raw_tension, flags, counter, corruption):
    payload = _tension_payload(raw_tension, flags, counter)
    data = bytearray(payload + bytes((reference_frame_crc(IDS.tension[0], payload),)))
    if corruption is not None:  # one byte changed, CRC byte included: CRC-8 sees every one
        index, mask = corruption
        data[index] ^= mask
    cell = LoadCell.from_config(CONFIG, 0)
    used = cell.handle(can.Message(arbitration_id=IDS.tension[0], data=data), 0.0)
    assert used == (corruption is None)
    reading = cell.reading()
    if used:
        assert reading is not None and reading.tension_n == pytest.approx(raw_tension * 1e-5)
    else:
        assert reading is None
        assert cell.health(0.0).rejected == {RejectReason.BAD_CRC: 1}


def test_one_drain_takes_every_frame_behind_an_unknown_id(bus_pair):
    # python-can's software filters make recv(timeout=0) return None at the first filtered
    # frame; with receive_ids ignored off socketcan, nothing is left behind for later cycles.
    controller, plant = bus_pair
    cell = LoadCell.from_config(CONFIG, 0)
    reader = BusReader(controller, [cell])
    for counter in range(5):
        plant.send(can.Message(arbitration_id=0x780, data=bytes(8), is_extended_id=False))
        plant.send(codec.encode_tension(IDS.tension[0], Tension(1.0 + counter, TensionFlag.NONE,
                                                                 counter)))
    assert reader.drain(now=0.0) == 10
    reading = cell.reading()
    assert reading is not None and reading.tension_n == 5.0
    assert reader.rejections.counts()[RejectReason.UNKNOWN_ID] == 5
