"""The demo summary's chatter figure: measured tension minus its own 25 ms moving average."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest

from firmware_host.apps.demo import Sample, tension_chatter_n
from firmware_host.core.state_machine import State

PERIOD_S = 0.002


def _samples(tension: Sequence[tuple[float | None, float | None]],
             states: list[State] | None = None) -> list[Sample]:
    states = states or [State.RUN] * len(tension)
    return [Sample(i * PERIOD_S, state, (2.0, 2.0), measured, 0.0, 0.0)
            for i, (measured, state) in enumerate(zip(tension, states, strict=True))]


def test_a_ramp_has_no_chatter_and_an_alternation_is_its_own_amplitude() -> None:
    ramp = [(2.0 + 0.5 * i * PERIOD_S, 3.0 - 0.1 * i * PERIOD_S) for i in range(500)]
    quiet = tension_chatter_n(_samples(ramp))
    assert quiet[0] == pytest.approx(0.0, abs=1e-12) and quiet[1] == pytest.approx(0.0, abs=1e-12)
    # +-0.05 N at the loop rate on wire 1 only: the 13-sample mean keeps 1/13 of it.
    wobbly = [(t1 + 0.05 * (-1) ** i, t2) for i, (t1, t2) in enumerate(ramp)]
    chatter = tension_chatter_n(_samples(wobbly))
    assert chatter[0] == pytest.approx(0.05 * 12 / 13, rel=1e-9)
    assert chatter[1] == pytest.approx(0.0, abs=1e-12)


def test_only_run_cycles_count_and_missing_readings_are_skipped() -> None:
    count = 300
    tension: list[tuple[float | None, float | None]] = [
        (2.0 + (0.3 * (-1) ** i if i < 100 else 0.0), 2.0) for i in range(count)]
    states = [State.PRETENSION] * 110 + [State.RUN] * (count - 110)
    assert tension_chatter_n(_samples(tension, states)) == [0.0, 0.0]
    tension[200] = (None, 2.0)
    chatter = tension_chatter_n(_samples(tension, states))
    assert chatter[0] == 0.0 and chatter[1] == 0.0  # the gap's windows are left out
    assert tension_chatter_n(_samples(tension[:1])) == [None, None]
    assert all(value is None or math.isfinite(value)
               for value in tension_chatter_n(_samples([(None, None)] * 50)))


def test_the_summary_table_prints_the_chatter(capsys: pytest.CaptureFixture[str]) -> None:
    from firmware_host.commands.demo import _print_table

    summary = {"mode": "lockstep", "cycles": 10, "run_cycles": 5, "final_state": "RUN",
               "tension_rms_error_n": [0.05, 0.06], "tension_chatter_n": [0.0123, 0.0456],
               "tip_angle_rms_error_rad": 0.02, "tip_angle_max_error_rad": 0.1,
               "tip_estimate_rms_error_rad": 0.01, "tip_estimate_mean_error_rad": 0.0,
               "max_tension_n": 6.0, "missed_deadlines": 0, "telemetry_path": "t.csv"}
    _print_table(summary)
    line = next(row for row in capsys.readouterr().out.splitlines() if "chatter" in row)
    assert line.split()[-2:] == ["0.0123,", "0.0456"]
