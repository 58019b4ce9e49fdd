"""The demo summary's chatter figure: measured tension minus its own 25 ms moving average."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest

from firmware_host.demo import Sample, tension_chatter_n
from firmware_host.state_machine import State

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
