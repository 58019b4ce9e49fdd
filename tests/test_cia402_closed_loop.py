"""The closed loop (executive + control law + plant) with each drive back-end, lock-step.

Covers test_odrive_* too: the ODrive run is the same loop with protocol "odrive".
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from controller.config import load_arm_config
from controller.control_config import load_control_config
from drivers.config import BusConfig, DriveConfig
from drivers.drives.registry import (
    drive_protocol,
)
from drivers.wirearm_codec import (
    DriveFault,
)
from firmware_host.core.executive import (
    Executive,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from sim.config import load_sim_config
from sim.lockstep import LockstepBus
from sim.plant import Plant
from sim.protocols import start_drives

pytestmark = pytest.mark.slow  # every test here steps the plant for seconds

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _run(protocol: str, seconds: float, fault_at_s: float | None = None
         ) -> tuple[list[tuple[float, State, FaultReason]], Executive, Plant]:
    node_ids = drive_protocol(protocol).default_node_ids  # ids that fit beside ours
    bus_config = BusConfig(drives=tuple(  # type: ignore[arg-type]
        DriveConfig(node_id=n, protocol=protocol) for n in node_ids))
    assert bus_config.validate() == []
    plant = Plant(load_sim_config(CONFIGS / "sim.yaml"), bus_config)
    control = load_control_config(CONFIGS / "control.yaml")
    states: list[tuple[float, State, FaultReason]] = []
    with LockstepBus(plant) as sim:
        executive = Executive(sim.controller_bus, load_arm_config(CONFIGS / "arm.yaml"),
                              control, bus_config)
        start_drives(plant, executive.drives)  # SDO start-up answered at plant time 0
        executive.startup(0.0)
        for k in range(1, round(seconds / control.period_s) + 1):
            now = k * control.period_s
            if fault_at_s is not None and abs(now - fault_at_s) < control.period_s / 2:
                plant.drives[0].raise_fault(DriveFault.OVERCURRENT)
            sim.advance_to(now)
            report = executive.cycle(now, control.period_s)
            if not states or states[-1][1:] != (report.state, report.fault):
                states.append((now, report.state, report.fault))
    return states, executive, plant


@pytest.mark.parametrize("protocol", ["cia402", "odrive"])
def test_start_up_pretension_and_run(protocol: str) -> None:
    states, executive, plant = _run(protocol, 2.2)
    # READY lasts no cycle with auto_run: the transitions, not the cycles, show it.
    assert [s for _, s, _ in states] == [State.WAIT_DEVICES, State.PRETENSION, State.RUN]
    assert [t.target for t in executive.machine.history] == [
        State.WAIT_DEVICES, State.PRETENSION, State.READY, State.RUN]
    assert executive.machine.fault_reason is FaultReason.NONE
    # The pretension, as the cells read it: before the routing friction, which the law's
    # friction compensation asks them to make up (up to the capstan ratio away).
    control = load_control_config(CONFIGS / "control.yaml")
    capstan = math.exp(control.routing_friction_coefficient * control.routing_wrap_angle_rad)
    tolerance_n = 0.1 + 2.0 * (capstan - 1.0)
    assert all(abs(t - 2.0) < tolerance_n for t in plant.truth().cell_tension_n)


@pytest.mark.parametrize("protocol", ["cia402", "odrive"])
def test_a_drive_fault_moves_the_executive_to_fault(protocol: str) -> None:
    states, executive, _ = _run(protocol, 2.0, fault_at_s=1.9)
    assert states[-1][1:] == (State.FAULT, FaultReason.DRIVE_FAULT)
    assert states[-1][0] - 1.9 <= 0.03  # EMCY / heartbeat within a few cycles
    detail = executive.drives[0].health(states[-1][0]).detail
    # An idle ODrive's watchdog also runs out once the setpoints stop (checked in every state)
    assert detail in ("EMCY 0x2310 (continuous over-current), register 0x03",
                      "axis error DC_BUS_OVER_CURRENT",
                      "axis error DC_BUS_OVER_CURRENT|WATCHDOG_TIMER_EXPIRED")
