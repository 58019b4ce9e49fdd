"""Reading a wirearm MCAP back (for `wirearm plot`), and the tee that feeds the CSV writer and
the MCAP/Foxglove sink from one executive.

The reader is the `mcap` package (the optional `foxglove` extra), independent of the SDK that
wrote the file: the per-cycle channel's JSON messages become the same columns as the CSV's.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

from firmware_host.apps.foxglove.channels import CYCLE_TOPIC
from firmware_host.apps.foxglove.sdk import EXTRA_HINT
from firmware_host.core.state_machine import State
from firmware_host.core.telemetry import COLUMNS, Record, TelemetrySink
from firmware_host.errors import UserError


class TelemetryTee:
    """Several sinks behind one: each record goes to each (each counts its own drops)."""

    def __init__(self, sinks: Sequence[TelemetrySink]) -> None:
        self.sinks = list(sinks)

    def record(self, values: Record) -> None:
        for sink in self.sinks:
            sink.record(values)

    @property
    def dropped(self) -> int:
        """The most any one sink dropped (a record is lost where a sink did not keep it)."""
        return max((sink.dropped for sink in self.sinks), default=0)


def _column_value(name: str, value: object) -> float:
    if name == "state":
        return float(State[str(value)].value)
    return math.nan if value is None else float(value)  # type: ignore[arg-type]


def read_mcap_telemetry(path: str | Path) -> dict[str, list[float]]:
    """The per-cycle channel of a wirearm MCAP as float columns (as `read_telemetry` gives
    for a CSV: the state name as its numeric value, null as NaN)."""
    try:
        from mcap.reader import make_reader
    except ImportError as err:
        raise UserError(f"reading MCAP needs the optional mcap package: {EXTRA_HINT}") from err
    columns: dict[str, list[float]] = {name: [] for name in COLUMNS}
    with Path(path).open("rb") as handle:
        reader = make_reader(handle)
        for _, _, message in reader.iter_messages(topics=[CYCLE_TOPIC]):
            row = json.loads(message.data)
            for name in COLUMNS:
                columns[name].append(_column_value(name, row.get(name)))
    if not columns["time_s"]:
        raise ValueError(f"{path} has no {CYCLE_TOPIC} messages (not a wirearm telemetry MCAP)")
    return columns
