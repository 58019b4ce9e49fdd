"""Lock-step closed-loop runs for the loop tests (executive + simulated plant, one clock)."""

from __future__ import annotations

import dataclasses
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
