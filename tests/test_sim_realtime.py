"""The real-time runner serves the plant on a bus against a clock: here a fake one.

`run_realtime` takes its clock as an argument; the bus below keeps the same fake time, so a
`recv(timeout)` with nothing to deliver moves the clock on by the timeout instead of sleeping.
Exact counts follow: every tick of the duration runs (a runner that stops early fails), a
stall is counted and its ticks skipped, never run in a burst. Real-time figures of the runner
on this machine belong in benchmarks/, not here.
"""

from __future__ import annotations

import threading
from collections import deque

import can

from drivers.wirearm_codec import (
    DriveCommand,
    DriveControl,
    decode_drive_status,
    encode_drive_command,
)
from sim.plant import Plant
from sim.realtime import RunStats, run_realtime
from tests.test_sim_support import quiet_config


class FakeTimeBus(can.BusABC):
    """A bus on fake time: frames scheduled for an instant arrive then; a receive with
    nothing due advances the time by its whole timeout. Sent frames are kept with their time."""

    def __init__(self) -> None:
        super().__init__(channel="fake-time")
        self.now_s = 100.0  # any origin: the runner counts from its first reading
        self.scheduled: deque[tuple[float, can.Message]] = deque()
        self.sent: list[tuple[float, can.Message]] = []

    def clock(self) -> float:
        return self.now_s

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # BusABC.recv would loop on the wall clock until the timeout passed: fake time here.
        if self.scheduled and self.scheduled[0][0] <= self.now_s + (timeout or 0.0):
            at_s, msg = self.scheduled.popleft()
            self.now_s = max(self.now_s, at_s)
            return msg
        self.now_s += timeout or 0.0
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise AssertionError("recv is overridden")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.now_s, msg))


def _run(duration_s: float, bus: FakeTimeBus, **kwargs: object) -> tuple[Plant, RunStats]:
    plant = Plant(quiet_config())
    stats = run_realtime(plant, bus, duration_s=duration_s, clock=bus.clock,
                         **kwargs)  # type: ignore[arg-type]
    bus.shutdown()
    return plant, stats


def _statuses(plant: Plant, bus: FakeTimeBus, index: int) -> list[tuple[float, can.Message]]:
    return [(t, m) for t, m in bus.sent if m.arbitration_id == plant.ids.drive_status[index]]


def test_every_tick_of_the_duration_runs_and_sends_its_status() -> None:
    bus = FakeTimeBus()
    plant, stats = _run(0.2, bus)
    assert (stats.ticks, stats.overruns, stats.missed_ticks, stats.send_errors) == (200, 0, 0, 0)
    statuses = _statuses(plant, bus, 0)
    assert len(statuses) == 200  # status_rate_hz 1000: one per 1 ms tick
    times = [t - 100.0 for t, _ in statuses]
    assert all(abs(t - 0.001 * (k + 1)) < 1e-9 for k, t in enumerate(times))  # on the grid
    assert stats.frames_out == len(bus.sent)
    assert abs(plant.time_s - 0.2) < 1e-9


def test_a_command_is_handled_when_it_arrives_and_acknowledged() -> None:
    bus = FakeTimeBus()
    plant = Plant(quiet_config())
    command_id = plant.ids.drive_command[0]
    bus.scheduled.append((100.0505, encode_drive_command(command_id, DriveCommand(
        0.0, 0.0, DriveControl.DISABLE, 5))))
    stats = run_realtime(plant, bus, duration_s=0.1, clock=bus.clock)
    bus.shutdown()
    assert stats.frames_in == 1 and stats.ticks == 100
    statuses = [(t - 100.0, decode_drive_status(m)) for t, m in _statuses(plant, bus, 0)]
    before = [s.accepted_counter for t, s in statuses if t < 0.0505]
    after = [s.accepted_counter for t, s in statuses if t > 0.0515]
    assert set(before) == {0} and set(after) == {5}  # acknowledged from the next tick on


def test_a_stall_is_counted_and_its_ticks_skipped_not_run_in_a_burst() -> None:
    bus = FakeTimeBus()

    def stall_once(plant: Plant) -> None:
        if abs(plant.time_s - 0.05) < 1e-9:
            bus.now_s += 0.0305  # the process is descheduled for 30.5 ms after this tick

    plant, stats = _run(0.2, bus, on_tick=stall_once)
    # The tick due at 51 ms runs late (at 80.5 ms), the 29 due from 52 to 80 ms are skipped,
    # the schedule goes on at 81 ms.
    assert stats.overruns == 1 and stats.missed_ticks == 29
    assert stats.ticks + stats.missed_ticks == 200
    times = [round(t - 100.0, 9) for t, _ in _statuses(plant, bus, 0)]
    assert len(times) == stats.ticks and len(set(times)) == len(times)  # no catch-up burst
    assert [t for t in times if 0.050 < t < 0.082] == [0.0805, 0.081]


def test_stop_ends_the_runner_at_the_tick_it_is_set() -> None:
    bus = FakeTimeBus()
    stop = threading.Event()

    def stop_at_50(plant: Plant) -> None:
        if abs(plant.time_s - 0.05) < 1e-9:
            stop.set()

    _, stats = _run(1.0, bus, stop=stop, on_tick=stop_at_50)
    assert stats.ticks == 50
