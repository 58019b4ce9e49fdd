"""The tension loop's correction is bounded: no reading reels a wire past the fault limit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.correction_bound import CorrectionBound
from firmware_host.core.state_machine import State
from tests.loop_support import CONTROL, make_loop
from tests.test_safety_commands import run_attacked
from tests.test_safety_tensions import TAKEOVER_S, forged_cell

COMPLIANCE = np.array([[0.00226, -0.00224], [-0.00227, 0.00229]])  # the shipped model's, m/N


def test_a_correction_under_the_limit_is_left_alone() -> None:
    bound = CorrectionBound(18.0)
    bound.set_compliance(COMPLIANCE, 0.01)
    assert bound.shift_rad((8.0, 2.0), 0.005, 0.003) == 0.0  # +6 N of the model's tension
    assert bound.shift_rad((8.0, 2.0), 0.3, -0.3) == 0.0  # differential: bends the arm
    assert bound.shifts == 0


def test_a_common_reel_in_past_the_limit_is_shifted_back_to_it() -> None:
    bound = CorrectionBound(18.0)
    bound.set_compliance(COMPLIANCE, 0.01)
    stiffness = np.linalg.inv(COMPLIANCE) * 0.01
    correction = np.array([0.05, 0.04])
    shift = bound.shift_rad((8.0, 2.0), *correction.tolist())
    assert shift < 0.0
    model = np.array([8.0, 2.0]) + stiffness @ (correction + shift)
    assert model.max() == pytest.approx(18.0)
    assert model[1] < 18.0 + 1e-9


@pytest.mark.slow
def test_both_cells_forged_low_cannot_pull_the_real_wires_past_the_fault_limit() -> None:
    """Both load cells replaced by a forger reading 1 N while the PI wants 2-8 N; the model
    cross-check opened (floor 100 N) to show the bound on its own: without it the PI pulled
    the real wires to 35.6 N."""
    control = dataclasses.replace(CONTROL, tension_check_floor_n=100.0)
    with make_loop(script="wait 3; jog 0.3 for 1.5; wait 3", control=control,
                   faults=[f"loadcell-silent@{TAKEOVER_S}",
                           f"loadcell-silent@{TAKEOVER_S}:device=2"]) as loop:
        forgers = (forged_cell(lambda: 1.0, 0), forged_cell(lambda: 1.0, 1))
        out = run_attacked(loop, TAKEOVER_S + 3.0,
                           lambda now, heard: forgers[0](now, heard) + forgers[1](now, heard))
        shifts = loop.executive.controller.correction_bound.shifts
    assert all(r.state is State.RUN for r in out["reports"] if r.time_s > TAKEOVER_S)
    peak = max(float(np.max(t.cell_tension_n)) for t in out["truths"])
    assert shifts > 0
    assert peak < CONTROL.over_tension_fault_n
