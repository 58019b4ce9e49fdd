"""The simulated truth joined to the controller's telemetry rows (the demo's, not the core's).

The executive never sees the plant: its rows leave `truth_tip_angle_rad` NaN. A run with a
simulated plant wraps its sink in `TruthJoin`, which fills the column with the plant's tip
angle at the moment the row is recorded (the end of the cycle, as the executive records it).
"""

from __future__ import annotations

from collections.abc import Callable

from firmware_host.core.telemetry import TRUTH_COLUMN, Record, TelemetryRow, TelemetrySink


class TruthJoin:
    """A `TelemetrySink` that fills the truth column of each row from `truth()` (rad) and
    passes the row on to `sink`."""

    def __init__(self, sink: TelemetrySink, truth: Callable[[], float]) -> None:
        self.sink = sink
        self.truth = truth

    @property
    def dropped(self) -> int:
        return self.sink.dropped

    def record(self, values: Record) -> None:
        self.sink.record(tuple.__new__(TelemetryRow, (
            *values[:TRUTH_COLUMN], self.truth(), *values[TRUTH_COLUMN + 1:])))
