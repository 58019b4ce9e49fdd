"""Lock-step closed loop: wall time per simulated second, and where it goes.

Run: `python -m benchmarks.bench_lockstep [--seconds 14]`. The default demo scenario (the
`wirearm demo --lockstep` jog script, tip weight at 6 s) runs through
`firmware_host.apps.lockstep_loop.LockstepLoop`: plant + executive + pendant on one simulated clock,
frames over the harness's in-process bus (`sim.local_bus`). Rows:

- *lock-step*: the loop as shipped, nothing timed inside it: wall s and CPU s of this process
  per simulated second, and the same in machine units (`benchmarks.machine_speed`);
- *split*: the same run again with each part timed (exclusive CPU time): the plant (`Plant.step`,
  `outgoing`, `handle`), the bus (`send`/`recv` on every end), the executive (`startup` and
  `cycle`, less the bus calls it makes) and the harness glue (the rest of `LockstepLoop.step`);
- *with the dense solve*: the plant on `CoupledArm.solve_reference` (the solver it had
  before), to show what the scalar solve buys in the same run;
- *bus alone*: the run's frame traffic replayed through python-can's `virtual` bus (what the
  harness used before: a deep copy per frame and receiver) and through `LocalHub`.

Not a test: it prints and never fails on a missed target. The issue's target is <= 0.3 s per
simulated second on the fast instance (machine unit ~2 µs there, see machine_speed).
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from benchmarks.machine_speed import speed_unit_us
from controller.config import ArmConfig, load_arm_config
from controller.control_config import ControlConfig, load_control_config
from drivers import BusConfig, load_bus_config
from drivers.config import FrameIds
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from firmware_host.apps.demo import DemoSettings, plant_config
from firmware_host.apps.lockstep_loop import LockstepLoop
from sim.config import SimConfig, load_sim_config
from sim.local_bus import LocalHub

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

TARGET_FAST_S_PER_S = 0.3  # the issue's, on the fast instance
FAST_UNIT_US = 2.0  # machine_speed's unit there


class Setup:
    """The demo's configs and operator frames."""

    def __init__(self) -> None:
        self.arm: ArmConfig = load_arm_config(CONFIGS / "arm.yaml")
        self.control: ControlConfig = load_control_config(CONFIGS / "control.yaml")
        self.bus: BusConfig = load_bus_config(CONFIGS / "bus.yaml")
        settings = DemoSettings(lockstep=True)
        self.sim: SimConfig = plant_config(load_sim_config(CONFIGS / "sim.yaml"), settings)
        steps = parse_jog_script(settings.script, self.bus.limits)
        self.frames = list(scheduled_frames(steps, OperatorFrames(FrameIds(self.bus))))

    def loop(self) -> LockstepLoop:
        return LockstepLoop(self.arm, self.control, self.bus, self.sim,
                            operator_frames=self.frames)


class Split:
    """Exclusive CPU time per bucket of wrapped calls (a wrapped call inside another is taken
    out of the outer one's time). Thread CPU time, not wall: on a shared machine the wall
    clock also counts the time other processes had the core."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._inner: list[float] = []

    def wrap(self, bucket: str, function: Callable[..., Any]) -> Callable[..., Any]:
        perf, inner = time.thread_time, self._inner

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = perf()
            inner.append(0.0)
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = perf() - start
                nested = inner.pop()
                self.seconds[bucket] += elapsed - nested
                self.calls[bucket] += 1
                if inner:
                    inner[-1] += elapsed
        return timed


def instrument(loop: LockstepLoop, split: Split) -> None:
    plant = loop.plant
    for name in ("step", "outgoing", "handle"):
        setattr(plant, name, split.wrap("plant", getattr(plant, name)))
    for end in loop.sim.hub.ends:
        end.send = split.wrap("bus", end.send)  # type: ignore[method-assign]
        end.recv = split.wrap("bus", end.recv)  # type: ignore[method-assign]
    executive = loop.executive
    executive.cycle = split.wrap("executive", executive.cycle)  # type: ignore[method-assign]
    executive.startup = split.wrap("executive", executive.startup)  # type: ignore[method-assign]
    loop.step = split.wrap("harness", loop.step)  # type: ignore[method-assign]


def timed_run(loop: LockstepLoop, seconds: float) -> tuple[float, float]:
    """(wall s, CPU s) of `loop.run(seconds)`."""
    wall, cpu = time.perf_counter(), time.process_time()
    loop.run(seconds)
    return time.perf_counter() - wall, time.process_time() - cpu


Operation = tuple[int, can.Message | None]  # (end index, frame sent or None for a recv)


def bus_operations(loop: LockstepLoop, seconds: float) -> list[Operation]:
    """Every send and recv a run makes on the loop's three ends (0 plant, 1 controller,
    2 pendant), in order."""
    operations: list[Operation] = []
    for index, end in enumerate(loop.sim.hub.ends[:3]):
        send, recv = end.send, end.recv

        def sent(msg: can.Message, timeout: float | None = None, *, _index: int = index,
                 _send: Callable[..., None] = send) -> None:
            operations.append((_index, msg))
            _send(msg, timeout)

        def received(timeout: float | None = None, *, _index: int = index,
                     _recv: Callable[..., can.Message | None] = recv) -> can.Message | None:
            operations.append((_index, None))
            return _recv(timeout)
        end.send = sent  # type: ignore[method-assign]
        end.recv = received  # type: ignore[method-assign]
    loop.run(seconds)
    return operations


def replay_cpu_s(ends: Sequence[can.BusABC], operations: list[Operation]) -> float:
    """CPU s to make the same sends and (non-blocking) receives on `ends`."""
    start = time.process_time()
    for index, msg in operations:
        if msg is None:
            ends[index].recv(timeout=0.0)
        else:
            ends[index].send(msg)
    return time.process_time() - start


def bench_bus(operations: list[Operation], receive_ids: Sequence[int]) -> tuple[float, float]:
    """(virtual CPU s, local CPU s) to carry the run's traffic with its three ends, the
    virtual ones as the harness opened them before (no filters on a virtual bus)."""
    channel = f"bench-lockstep-{next(_channels)}"
    virtual = [can.Bus(channel=channel, interface="virtual", ignore_config=True)
               for _ in range(3)]
    try:
        virtual_s = replay_cpu_s(virtual, operations)
    finally:
        for bus in virtual:
            bus.shutdown()
    hub = LocalHub(channel)
    local = [hub.endpoint(receive_ids), hub.endpoint(), hub.endpoint(receive_ids=())]
    try:
        local_s = replay_cpu_s(local, operations)
    finally:
        for end in local:
            end.shutdown()
    return virtual_s, local_s


_channels = itertools.count()


def _row(label: str, seconds: float, simulated_s: float, unit_us: float, note: str = "") -> None:
    per_s = seconds / simulated_s
    print(f"  {label:<34} {per_s:8.3f} s {per_s * 1e6 / unit_us / 1e3:8.1f} ku  {note}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=14.0, help="simulated s per run")
    args = parser.parse_args(argv)
    simulated_s = args.seconds
    setup = Setup()
    unit_us = speed_unit_us()
    print(f"== bench_lockstep: default demo scenario, {simulated_s:g} simulated s per run ==")
    print(f"  machine speed unit: {unit_us:.2f} µs (u; ~{FAST_UNIT_US:g} µs on the fast "
          f"instance); costs per simulated second, in s and in thousands of units")
    with setup.loop() as loop:
        wall_s, cpu_s = timed_run(loop, simulated_s)
    _row("lock-step, wall", wall_s, simulated_s, unit_us)
    _row("lock-step, CPU", cpu_s, simulated_s, unit_us)
    split = Split()
    with setup.loop() as loop:
        instrument(loop, split)
        _, split_cpu_s = timed_run(loop, simulated_s)
        ticks = loop.plant.steps
    other_s = split_cpu_s - sum(split.seconds.values())
    for bucket in ("plant", "bus", "executive", "harness"):
        _row(f"  split: {bucket}", split.seconds[bucket], simulated_s, unit_us,
             f"{split.calls[bucket]} calls")
    _row("  split: outside the loop's step", other_s, simulated_s, unit_us)
    print(f"  plant per tick in the loop: {split.seconds['plant'] / ticks * 1e6:.1f} µs "
          f"({ticks} ticks, frames handled included)")
    with setup.loop() as loop:
        loop.plant.arm.solve = loop.plant.arm.solve_reference  # type: ignore[method-assign]
        dense_wall_s, dense_cpu_s = timed_run(loop, simulated_s)
    _row("with the dense solve, wall", dense_wall_s, simulated_s, unit_us)
    _row("with the dense solve, CPU", dense_cpu_s, simulated_s, unit_us)
    with setup.loop() as loop:
        operations = bus_operations(loop, simulated_s)
        receive_ids = loop.plant.ids.plant_receive_ids()
    virtual_s, local_s = bench_bus(operations, receive_ids)
    frames = sum(1 for _, msg in operations if msg is not None)
    _row("bus alone: python-can virtual, CPU", virtual_s, simulated_s, unit_us,
         f"{frames} frames sent, {len(operations) - frames} recv calls")
    _row("bus alone: LocalHub, CPU", local_s, simulated_s, unit_us)
    target_here = TARGET_FAST_S_PER_S * unit_us / FAST_UNIT_US
    print(f"  target: <= {TARGET_FAST_S_PER_S:g} s per simulated s on the fast instance, "
          f"scaled by the unit {target_here:.2f} s here: CPU {cpu_s / simulated_s:.3f} s "
          f"({'met' if cpu_s / simulated_s <= target_here else 'not met'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
