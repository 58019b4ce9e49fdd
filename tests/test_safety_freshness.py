"""Freshness from the frames' own timestamps (issue 17, findings 5 and 6)."""

from __future__ import annotations

import can

from drivers import wirearm_codec as codec
from drivers.config import BusConfig, FrameIds
from drivers.dispatch import BusReader
from drivers.health import HealthState, RejectReason
from drivers.loadcell import LoadCell
from drivers.rx_clock import REANCHOR_AFTER_S, ReceptionClock
from drivers.wirearm_codec import Tension, TensionFlag

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)
BUS_CLOCK_S = 1000.0  # the bus stamps frames on its own clock, far from the loop's


class QueueBus(can.BusABC):
    """A receive queue the test fills between drains."""

    def __init__(self) -> None:
        super().__init__(channel="queue")
        self.pending: list[can.Message] = []

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.pending.pop(0) if self.pending else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        del msg, timeout


def stamped(counter: int, sent_s: float, newtons: float = 2.0) -> can.Message:
    msg = codec.encode_tension(IDS.tension[0], Tension(newtons, TensionFlag.NONE, counter % 16))
    msg.timestamp = sent_s + BUS_CLOCK_S
    return msg


def test_a_backlog_of_old_readings_is_not_taken_as_fresh() -> None:
    """Finding 6: behind a flood, 200 ms old readings were used as fresh (drain time)."""
    bus = QueueBus()
    cell = LoadCell.from_config(CONFIG, 0)
    reader = BusReader(bus, [cell], max_age_s=CONFIG.timing.tension_stale_after_s)
    period = 0.002
    for k in range(100):  # a healthy stream: one frame per cycle
        bus.pending.append(stamped(k, k * period))
        reader.drain(k * period + 0.0002)
    assert cell.health_state(99 * period) is HealthState.FRESH
    # A flood held the frames back: what comes now was sent 200 ms ago.
    now = 99 * period + 0.2
    bus.pending += [stamped(100 + k, 99 * period + 0.001 * k, newtons=9.0) for k in range(5)]
    reader.drain(now)
    assert cell.tension_n() == 2.0  # none of the old readings became the reading
    assert cell.health_state(now) is HealthState.STALE
    assert reader.health().rejected[RejectReason.STALE_FRAME] == 5


def test_fresh_frames_on_another_clock_are_fresh() -> None:
    clock = ReceptionClock()
    for k in range(50):
        now = 5.0 + k * 0.002
        clock.start_drain(now)
        received = clock.received_s(now - 0.0003 + BUS_CLOCK_S, now)
        clock.end_drain(now)
        assert now - received <= 0.0003 + 1e-9


def test_the_offset_is_not_moved_by_a_backlog_and_follows_a_clock_step() -> None:
    clock = ReceptionClock()
    clock.start_drain(1.0)
    clock.received_s(1.0 + BUS_CLOCK_S, 1.0)
    clock.end_drain(1.0)
    clock.start_drain(1.5)
    assert 1.5 - clock.received_s(1.3 + BUS_CLOCK_S, 1.5) >= 0.199  # old stays old
    clock.end_drain(1.5)
    # The bus clock steps back by 10 s: after REANCHOR_AFTER_S the new offset is taken.
    now = 2.0
    while now < 2.0 + REANCHOR_AFTER_S + 0.01:
        clock.start_drain(now)
        clock.received_s(now - 10.0 + BUS_CLOCK_S, now)
        clock.end_drain(now)
        now += 0.002
    clock.start_drain(now)
    assert now - clock.received_s(now - 10.0 + BUS_CLOCK_S, now) < 0.01
    assert clock.reanchors == 1


def test_frames_without_a_timestamp_are_received_at_the_drain() -> None:
    clock = ReceptionClock()
    clock.start_drain(3.0)
    assert clock.received_s(0.0, 3.0) == 3.0
