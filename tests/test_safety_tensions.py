"""Load cells cross-checked against the model (issue 17, finding 3)."""

from __future__ import annotations

from collections.abc import Callable

import can
import numpy as np
import pytest

from controller.control_types import ControlOutput
from drivers import (
    wirearm_codec as codec,
)
from drivers.wirearm_codec import (
    Tension,
    TensionFlag,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from firmware_host.core.tension_check import (
    TensionCrossCheck,
)
from tests.loop_support import CONTROL, IDS, make_loop
from tests.test_safety_commands import Attack, run_attacked

pytestmark = pytest.mark.slow  # lock-step runs of seconds under attack

TAKEOVER_S = 4.0


def forged_cell(reading_n: Callable[[], float], index: int = 0) -> Attack:
    """From TAKEOVER_S the real load cell is silent and a forger sends in its place: valid CRC,
    counters advancing from the real ones, the reading `reading_n()` gives."""
    cell_id = IDS.tension[index]
    counter = [0]

    def attack(now: float, heard: list[can.Message]) -> list[can.Message]:
        for msg in heard:
            if msg.arbitration_id == cell_id:
                counter[0] = codec.decode_tension(msg).counter
        if now < TAKEOVER_S:
            return []
        counter[0] = (counter[0] + 1) % codec.COUNTER_MODULO
        return [codec.encode_tension(cell_id, Tension(reading_n(), TensionFlag.NONE,
                                                      counter[0]))]
    return attack


def test_a_load_cell_reading_a_fifth_of_its_wire_never_takes_it_past_the_limits() -> None:
    """From TAKEOVER_S the load cell's frames (valid, advancing) read a fifth of the real tension,
    as a forger or a failed gain would: the PI then pulls the real wire to five times the desired
    tension, which no check on the reading alone can see."""
    script = "wait 3; jog 0.3 for 1.5; wait 3"
    with make_loop(script=script, faults=[f"loadcell-silent@{TAKEOVER_S}:device=1"]) as loop:
        attack = forged_cell(lambda: 0.2 * float(loop.plant.truth().cell_tension_n[0]))
        out = run_attacked(loop, TAKEOVER_S + 3.0, attack)
    after = [r for r in out["reports"] if r.time_s > TAKEOVER_S]
    peaks = [float(t.cell_tension_n[0]) for r, t in zip(out["reports"], out["truths"],
                                                        strict=True) if r.time_s > TAKEOVER_S]
    faulted = next((r for r in after if r.state is State.FAULT), None)
    if faulted is not None:
        # With the original law the antagonistic pair answered first: the other wire went
        # slack (SLACK_WIRE).
        assert faulted.time_s - TAKEOVER_S < 1.0
        assert faulted.fault in (FaultReason.SLACK_WIRE, FaultReason.TENSION_MISMATCH)
    else:
        # The shipped law takes up the slack, and the cross-check's bound (the whole allowed
        # tension span, since a healthy stiff-heavy plant's residual reaches 8.8 N) is not
        # crossed (13.3 N here): the forgery goes undetected, but the real wire stays inside
        # the tension the law may command (docs/safety.md, what the cross-check cannot see).
        assert max(peaks) < CONTROL.max_tension_n
    assert max(peaks) < CONTROL.over_tension_fault_n


def test_the_shipped_plant_with_the_demo_jogs_stays_well_inside_the_bound() -> None:
    from firmware_host.apps.demo import DEMO_SCRIPT

    with make_loop(script=DEMO_SCRIPT) as loop:
        out = run_attacked(loop, 10.0, lambda now, heard: [])
        check = loop.executive.tension_check
    assert {r.fault for r in out["reports"]} == {FaultReason.NONE}
    assert 0.0 < check.max_residual_n < 0.5 * check.bound_n


def cross_check() -> TensionCrossCheck:
    return TensionCrossCheck(np.array([[0.002, -0.0019], [-0.0019, 0.002]]), 0.01, bound_n=3.0)


def output(desired: tuple[float, float]) -> ControlOutput:
    return ControlOutput((0.0, 0.0), (0.0, 0.0), desired, (0.1, -0.1), (0.0, 0.0), 0.0, 0.0,
                         True, False)


def test_a_reading_far_from_the_prediction_faults_after_the_persistence() -> None:
    check = cross_check()
    zero = (1.0, 2.0)
    on_model = (1.1, 1.9)  # zero + feedforward: the predicted tensions are the desired ones
    assert not check.mismatch(output((5.0, 5.0)), zero, on_model, (5.5, 4.0), 0.0)
    assert not check.mismatch(output((5.0, 5.0)), zero, on_model, (0.3, 5.0), 0.01)
    assert not check.mismatch(output((5.0, 5.0)), zero, on_model, (0.3, 5.0), 0.03)
    assert check.mismatch(output((5.0, 5.0)), zero, on_model, (0.3, 5.0), 0.07)
    assert check.residual_n[0] == pytest.approx(-4.7)


def test_the_prediction_follows_the_reel_in() -> None:
    check = cross_check()
    compliance = np.array([[0.002, -0.0019], [-0.0019, 0.002]])
    reel_in_rad = np.array([0.001, 0.0])
    expected = np.array([5.0, 5.0]) + np.linalg.solve(compliance, 0.01 * reel_in_rad)
    check.mismatch(output((5.0, 5.0)), (1.0, 2.0), (1.101, 1.9), tuple(expected.tolist()), 0.0)
    assert check.residual_n == pytest.approx((0.0, 0.0), abs=1e-9)
