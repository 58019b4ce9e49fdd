"""What one executive cycle did (`CycleReport`), and its row in the telemetry log."""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.control_law import ControlOutput
from firmware_host.core.state_machine import FaultReason, State
from firmware_host.core.telemetry import TelemetryRow


@dataclass
class CycleReport:
    """What one cycle did, for telemetry and status lines."""

    time_s: float
    state: State
    fault: FaultReason
    output: ControlOutput | None
    tension_n: tuple[float | None, float | None]
    pulley_angle_rad: tuple[float | None, float | None]


def telemetry_record(report: CycleReport, lateness_s: float, compute_s: float,
                     truth_tip_angle_rad: float, missed_deadlines: int) -> TelemetryRow:
    """The report as one telemetry row (NaN where nothing is).

    Built with `tuple.__new__` from the fields in `TelemetryRow` order: the generated
    `TelemetryRow(...)` costs a Python call of 22 arguments every cycle (3x the tuple);
    tests/test_loop_units.py checks each field by name."""
    nan = math.nan
    output = report.output
    tension1, tension2 = report.tension_n
    position1, position2 = report.pulley_angle_rad
    if output is None:
        target = model_tip = estimated_tip = nan
        desired = command = feedforward = correction = (nan, nan)
    else:
        target, model_tip = output.target_tip_angle_rad, output.model_tip_angle_rad
        estimated_tip = output.estimated_tip_angle_rad
        desired, command = output.desired_tension_n, output.pulley_command_rad
        feedforward, correction = output.feedforward_rad, output.correction_rad
    return tuple.__new__(TelemetryRow, (
        report.time_s, lateness_s, compute_s, report.state.name, int(report.fault),
        target, model_tip, truth_tip_angle_rad, *desired,
        nan if tension1 is None else tension1, nan if tension2 is None else tension2,
        *command,
        nan if position1 is None else position1, nan if position2 is None else position2,
        *feedforward, *correction, missed_deadlines, estimated_tip,
    ))
