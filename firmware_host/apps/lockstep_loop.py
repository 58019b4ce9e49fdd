"""The executive and the simulated plant in one thread: on a simulated clock (deterministic,
fast), or paced by the wall clock for the real-time demo (`advance_world` + `run_loop`).

Each control period: the plant advances to the cycle's time (receiving the commands the
controller sent last cycle, and sending its status and tension frames), operator frames due by
then go out from a pendant node, then the executive runs one cycle at that time. The frames all
travel between `can.BusABC` ends of the harness's in-process hub (`sim.local_bus`), so the
controller's receive path is the python-can one; `open_listener` adds an end that sees them.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType

import can

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from controller.experiment import ExperimentProgram
from drivers import BusConfig, MotorDrive
from firmware_host.apps.foxglove.remote_jog import RemoteJog
from firmware_host.apps.truth_telemetry import TruthJoin
from firmware_host.core.executive import CycleReport, Executive
from firmware_host.core.state_machine import State
from firmware_host.core.telemetry import TelemetrySink
from sim.config import SimConfig
from sim.faults import FaultSpec
from sim.lockstep import LockstepBus
from sim.plant import Plant
from sim.protocols import start_drives
from sim.truth import Truth

OperatorFrames = Sequence[tuple[float, can.Message]]
_channel_numbers = itertools.count()


@dataclass
class LockstepRun:
    """Everything a closed-loop lock-step run produced, cycle by cycle."""

    reports: list[CycleReport] = field(default_factory=list)
    truths: list[Truth] = field(default_factory=list)


class LockstepLoop:
    """Executive + plant + an operator pendant, stepped one control period at a time."""

    def __init__(self, arm: ArmConfig, control: ControlConfig, bus_config: BusConfig,
                 sim_config: SimConfig, *, faults: Sequence[FaultSpec] | None = None,
                 operator_frames: OperatorFrames = (),
                 telemetry: TelemetrySink | None = None,
                 drives: Sequence[MotorDrive] | None = None,
                 experiment: ExperimentProgram | None = None,
                 remote_jog: RemoteJog | None = None) -> None:
        # The truth is read in-process here; on the bus its frames would only be counted
        # as unknown IDs by the controller (which has no kernel filter on a virtual bus).
        sim_config = dataclasses.replace(sim_config, truth_rate_hz=0.0)
        self.plant = Plant(sim_config, bus_config, faults=faults)
        channel = f"wirearm-loop-{next(_channel_numbers)}"
        self.channel = channel
        self.sim = LockstepBus(self.plant, channel=channel)
        self._pendant = self.sim.open_endpoint(receive_ids=())  # sends only
        # The plant's truth joins the telemetry rows here: the executive never sees it.
        self.truth_telemetry = (None if telemetry is None else
                                TruthJoin(telemetry, lambda: self.plant.truth().tip.angle_rad))
        try:
            self.executive = Executive(
                self.sim.controller_bus, arm, control, bus_config,
                telemetry=self.truth_telemetry, drives=drives, experiment=experiment,
                remote_jog=remote_jog)
        except Exception:
            self.close()
            raise
        self.period_s = control.period_s
        self._operator = sorted(operator_frames, key=lambda item: item[0])
        self._next_operator = 0
        self.cycle_index = 0

    def open_listener(self, receive_ids: Iterable[int] | None = None) -> can.BusABC:
        """A bus end that receives what the plant, the controller and the pendant send from
        now on (tests: heartbeats, commands); closed with the loop if not before."""
        return self.sim.open_endpoint(receive_ids)

    def send_operator(self, frame: can.Message) -> None:
        """Send one frame from the pendant now (tests: e-stop, commands)."""
        self._pendant.send(frame)

    def advance_world(self, now: float) -> Truth:
        """Everything but the controller up to `now`: the plant (which first receives the
        commands sent so far) and the pendant's frames that are due."""
        if self.executive.machine.state is State.STARTUP:
            # Blocking start-up sequences (CiA 402 SDO) need a plant that answers at once:
            # start_drives runs them against it before the executive's own startup (a no-op
            # for drives already configured).
            start_drives(self.plant, self.executive.drives)
            self.executive.startup(now)
        truth = self.sim.advance_to(now)
        while (self._next_operator < len(self._operator)
               and self._operator[self._next_operator][0] <= now + 1e-12):
            self._pendant.send(self._operator[self._next_operator][1])
            self._next_operator += 1
        return truth

    def step(self) -> tuple[CycleReport, Truth]:
        """One control period on the simulated clock: the world to t, then one cycle."""
        self.cycle_index += 1
        now = self.cycle_index * self.period_s
        truth = self.advance_world(now)
        report = self.executive.cycle(now, self.period_s)
        return report, truth

    def run(self, duration_s: float,
            on_cycle: Callable[[CycleReport, Truth], None] | None = None) -> LockstepRun:
        result = LockstepRun()
        cycles = round(duration_s / self.period_s)
        for _ in range(cycles):
            report, truth = self.step()
            result.reports.append(report)
            result.truths.append(truth)
            if on_cycle is not None:
                on_cycle(report, truth)
        return result

    def close(self) -> None:
        self.sim.close()

    def __enter__(self) -> LockstepLoop:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()
