"""Lock-step closed-loop runs for the loop tests (executive + simulated plant, one clock)."""

from __future__ import annotations

import copy
import copyreg
import dataclasses
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import can

from controller.config import ArmConfig, load_arm_config
from controller.control_config import ControlConfig, load_control_config
from drivers import BusConfig, MotorDrive, load_bus_config
from drivers.config import FrameIds
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from drivers.wirearm_codec import (
    decode_heartbeat,
)
from firmware_host.apps.lockstep_loop import (
    LockstepLoop,
)
from firmware_host.core.executive import (
    CycleReport,
)
from firmware_host.core.state_machine import (
    State,
)
from firmware_host.core.telemetry import (
    TelemetrySink,
)
from sim.config import SimConfig, load_sim_config
from sim.faults import FaultSpec, parse_fault
from sim.truth import Truth
from tests.conftest import REPO

ARM: ArmConfig = load_arm_config(REPO / "configs" / "arm.yaml")
CONTROL: ControlConfig = load_control_config(REPO / "configs" / "control.yaml")
BUS: BusConfig = load_bus_config(REPO / "configs" / "bus.yaml")
SIM: SimConfig = load_sim_config(REPO / "configs" / "sim.yaml")
IDS = FrameIds(BUS)
PERIOD_S = CONTROL.period_s


@dataclass
class Trace:
    """Cycle by cycle: reports, truths and the heartbeats seen on the bus."""

    reports: list[CycleReport] = field(default_factory=list)
    truths: list[Truth] = field(default_factory=list)
    heartbeats: list[tuple[int, int]] = field(default_factory=list)  # (state, fault code)

    def first_time(self, state: State) -> float | None:
        return next((r.time_s for r in self.reports if r.state is state), None)


def make_loop(*, control: ControlConfig = CONTROL, sim: SimConfig = SIM,
              faults: Sequence[str] = (), script: str = "",
              drives: Sequence[MotorDrive] | None = None,
              bus: BusConfig = BUS, telemetry: TelemetrySink | None = None) -> LockstepLoop:
    # The scripted pendant stays connected (its e-stop stream is maintained) for a minute.
    frames = list(scheduled_frames(parse_jog_script(script, bus.limits),
                                   OperatorFrames(FrameIds(bus)), until_s=60.0)) if script else []
    specs: list[FaultSpec] = [parse_fault(text) for text in faults]
    return LockstepLoop(ARM, control, bus, sim, faults=specs or None, operator_frames=frames,
                        drives=drives, telemetry=telemetry)


def run(loop: LockstepLoop, seconds: float, trace: Trace | None = None) -> Trace:
    """Step `loop` for `seconds`, listening to the heartbeat on the same channel."""
    trace = trace or Trace()
    listener = loop.open_listener()
    try:
        for _ in range(round(seconds / loop.period_s)):
            report, truth = loop.step()
            trace.reports.append(report)
            trace.truths.append(truth)
            while (msg := listener.recv(timeout=0.0)) is not None:
                if msg.arbitration_id == IDS.heartbeat:
                    beat = decode_heartbeat(msg)
                    trace.heartbeats.append((beat.state, beat.fault_code))
    finally:
        listener.shutdown()
    return trace


def no_weight(sim: SimConfig = SIM) -> SimConfig:
    return dataclasses.replace(sim, scenario=dataclasses.replace(sim.scenario, tip_loads=()))


def send(loop: LockstepLoop, frame: can.Message) -> None:
    loop.send_operator(frame)


# Every scenario of the default plant is in RUN by then, and no test acts before it.
STARTED_S = 2.5


def _twin(loop: LockstepLoop) -> LockstepLoop:
    """A deep copy of `loop`: plant, executive, hub and bus ends. A bus end's condition
    variable cannot be copied; the twin's ends get fresh ones (nothing waits on a copy)."""
    copyreg.dispatch_table[threading.Condition] = lambda _: (threading.Condition, ())
    try:
        return copy.deepcopy(loop)
    finally:
        del copyreg.dispatch_table[threading.Condition]


class StartedLoops:
    """Start-up shared between tests: one loop per (sim, bus) config is stepped to STARTED_S
    once, and each test gets its own copy of it (lock-step is deterministic: no wall clock,
    seeded noise, so a copy goes on exactly as a fresh loop would; test_loop_fork checks it).

    Only for loops that `make_loop(sim=..., bus=..., script=..., faults=...)` would build:
    default control, the configured drives. Faults must start after STARTED_S
    (before their start a fault changes nothing in the plant). Not for CiA 402 drives: their
    canopen SDO client holds locks that cannot be copied."""

    def __init__(self) -> None:
        self._started: dict[tuple[SimConfig, BusConfig, str],
                            tuple[LockstepLoop, Trace]] = {}

    def fork(self, *, sim: SimConfig = SIM, bus: BusConfig = BUS, script: str = "",
             faults: Sequence[str] = ()) -> tuple[LockstepLoop, Trace]:
        """A loop at STARTED_S and a copy of the trace of its start-up (extend it with
        `run(loop, seconds, trace)` to get the trace a fresh loop's run would give)."""
        specs = tuple(parse_fault(text) for text in faults)
        early = [str(spec) for spec in specs if spec.start_s <= STARTED_S]
        if early:
            raise ValueError(f"faults {early} start before the fork at {STARTED_S} s")
        key = (sim, bus, script)
        if key not in self._started:
            # Kept as a twin, and the original closed at once: the twin's ends are not open
            # ends of the hub (tests/conftest.py's guard counts those per test).
            with make_loop(sim=sim, bus=bus, script=script) as loop:
                trace = run(loop, STARTED_S)
                self._started[key] = (_twin(loop), trace)
        started, trace = self._started[key]
        loop = _twin(started)
        if specs:
            loop.plant.faults = specs  # as make_loop(faults=...) gives them to the plant
        return loop, Trace(list(trace.reports), list(trace.truths), list(trace.heartbeats))

    def close(self) -> None:
        for loop, _ in self._started.values():
            loop.close()
