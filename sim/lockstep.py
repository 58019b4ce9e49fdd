"""Lock-step harness: the plant and the controller on one simulated clock, in one process.

    clock = SimClock()
    with LockstepBus(Plant(load_sim_config(...)), clock=clock) as sim:
        bus = sim.controller_bus          # give this to the controller (BusReader/BusWriter)
        for cycle in range(n):
            sim.advance_to(cycle * period_s)   # plant frames up to now are now in `bus`
            ...controller: drain bus with now=clock(), update, send commands on bus...

`advance_to(t)` first hands the plant every frame the controller sent since the last call
(stamped with the clock's time before the advance, when they were sent), then steps the plant
on its own fixed grid (`step_period_s`) up to t, sending each tick's frames on the bus.
Frames travel between `can.BusABC` ends of an in-process hub (`sim.local_bus`, stamped with
the simulated clock), so the controller's receive path is the python-can one it uses on
hardware, without the virtual bus's deep copy per frame. More ends (a pendant, a test's
listener) come from `open_endpoint`; the harness shuts down those it made. Deterministic: no
thread, no wall clock, seeded noise.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from types import TracebackType

import can

from sim.local_bus import LocalBus, LocalHub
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
    """A plant behind a private in-process bus (`LocalHub`), advanced by the caller.

    plant: the plant (its start time should equal the clock's); clock: shared SimClock
    (default: a new one at plant.time_s); controller_receive_ids: filter for the controller's
    end (default: everything, truth frames included); channel: the hub's name on received
    frames (default: a fresh unique one). The plant's end takes only the plant's IDs.
    """

    def __init__(self, plant: Plant, *, clock: SimClock | None = None,
                 controller_receive_ids: Iterable[int] | None = None,
                 channel: str | None = None) -> None:
        self.plant = plant
        self.clock = clock or SimClock(plant.time_s)
        self.channel = channel or f"wirearm-lockstep-{next(_channel_numbers)}"
        self.hub = LocalHub(self.channel, clock=self.clock)
        self._ends: list[LocalBus] = []
        self._plant_bus = self.open_endpoint(plant.ids.plant_receive_ids())
        self.controller_bus: can.BusABC = self.open_endpoint(controller_receive_ids)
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
            self.clock.now_s = max(self.clock.now_s, tick_s)  # the frames' timestamps
            self.plant.step(tick_s)
            for frame in self.plant.outgoing(tick_s):
                self._plant_bus.send(frame)
                self.frames_from_plant += 1
        self.clock.now_s = max(self.clock.now_s, t_s)
        return self.plant.truth()

    def open_endpoint(self, receive_ids: Iterable[int] | None = None) -> LocalBus:
        """Another end on this harness's bus (None: every frame; empty: send only), shut
        down with the harness (or earlier by its user)."""
        end = self.hub.endpoint(receive_ids)
        self._ends.append(end)
        return end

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
        for end in self._ends:
            end.shutdown()

    def __enter__(self) -> LockstepBus:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()
