"""Lock-step harness: the plant and the controller on one simulated clock, in one process.

    clock = SimClock()
    with LockstepBus(Plant(load_sim_config(...)), clock=clock) as sim:
        bus = sim.controller_bus          # give this to the controller (BusReader/BusWriter)
        for cycle in range(n):
            sim.advance_to(cycle * period_s)   # plant frames up to now are now in `bus`
            ...controller: drain bus with now=clock(), update, send commands on bus...

`advance_to(t)` first hands the plant every frame the controller sent since the last call
(stamped with the clock's time before the advance, when they were sent), then steps the plant
on its own fixed grid (`step_period_s`) up to t, sending each tick's frames on the virtual bus.
Frames go through a real python-can virtual bus pair, so the controller's receive path is the
one it uses on hardware. Deterministic: no thread, no wall clock, seeded noise.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from types import TracebackType

import can

from drivers.bus import open_bus
from drivers.config import InterfaceConfig
from sim.plant import Plant
from sim.truth import Truth

_channel_numbers = itertools.count()


class SimClock:
    """A simulated monotonic clock in seconds; call it like `time.monotonic`."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> float:
        if dt_s < 0.0:
            raise ValueError(f"a clock only moves forward, got dt = {dt_s!r} s")
        self.now_s += dt_s
        return self.now_s


class LockstepBus:
    """A plant behind a private python-can virtual channel, advanced by the caller.

    plant: the plant (its start time should equal the clock's); clock: shared SimClock
    (default: a new one at plant.time_s); controller_receive_ids: filter for the controller's
    end (default: everything, truth frames included); channel: virtual channel name (default:
    a fresh unique one, so tests never see each other's frames).
    """

    def __init__(self, plant: Plant, *, clock: SimClock | None = None,
                 controller_receive_ids: Iterable[int] | None = None,
                 channel: str | None = None) -> None:
        self.plant = plant
        self.clock = clock or SimClock(plant.time_s)
        name = channel or f"wirearm-lockstep-{next(_channel_numbers)}"
        interface = InterfaceConfig(interface="virtual", channel=name)
        self._plant_bus = open_bus(interface, receive_ids=plant.ids.plant_receive_ids())
        try:
            self.controller_bus = open_bus(interface, receive_ids=controller_receive_ids)
        except Exception:
            self._plant_bus.shutdown()
            raise
        self._period_s = plant.config.step_period_s
        self._tick = round(plant.time_s / self._period_s)
        self.frames_to_plant = 0
        self.frames_from_plant = 0

    def advance_to(self, t_s: float) -> Truth:
        """Deliver the controller's frames, then step the plant's ticks up to t_s."""
        if t_s < self.clock.now_s - 1e-12:
            raise ValueError(f"cannot go back in time: {t_s} s < {self.clock.now_s} s")
        self.deliver()
        while (self._tick + 1) * self._period_s <= t_s + 1e-9:
            self._tick += 1
            tick_s = self._tick * self._period_s
            self.plant.step(tick_s)
            for frame in self.plant.outgoing(tick_s):
                self._plant_bus.send(frame)
                self.frames_from_plant += 1
        self.clock.now_s = max(self.clock.now_s, t_s)
        return self.plant.truth()

    def advance(self, dt_s: float) -> Truth:
        return self.advance_to(self.clock.now_s + dt_s)

    def deliver(self) -> int:
        """Hand every frame waiting for the plant to it, at the clock's current time."""
        delivered = 0
        while (msg := self._plant_bus.recv(timeout=0.0)) is not None:
            self.plant.handle(msg, self.clock.now_s)
            delivered += 1
        self.frames_to_plant += delivered
        return delivered

    def drain_controller(self) -> list[can.Message]:
        """Everything waiting at the controller's end (for tests that act as the controller)."""
        frames = []
        while (msg := self.controller_bus.recv(timeout=0.0)) is not None:
            frames.append(msg)
        return frames

    def close(self) -> None:
        self.controller_bus.shutdown()
        self._plant_bus.shutdown()

    def __enter__(self) -> LockstepBus:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()
