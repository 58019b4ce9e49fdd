"""Load cells cross-checked against the model (issue 17, finding 3)."""

from __future__ import annotations

import math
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
from firmware_host.core.cycle_report import (
    CycleReport,
)
from firmware_host.core.state_machine import (
    FaultReason,
    State,
)
from firmware_host.core.tension_check import (
    TensionBound,
    TensionCrossCheck,
)
from sim.config import (
    SimConfig,
)
from sim.variants import (
    FAMILY,
    PlantVariant,
    apply_variant,
)
from tests.loop_support import (
    ARM,
    CONTROL,
    IDS,
    SIM,
    make_loop,
)
from tests.test_safety_commands import Attack, run_attacked

pytestmark = pytest.mark.slow  # lock-step runs of seconds under attack
SPREAD_OVER_WORKERS = True  # one lock-step run per test, none shared (tests/conftest.py)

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


def fifth_forgery(sim: SimConfig = SIM) -> tuple[list[CycleReport], list[float]]:
    """From TAKEOVER_S the load cell's frames (valid, advancing) read a fifth of the real tension,
    as a forger or a failed gain would: the PI then pulls the real wire to five times the desired
    tension, which no check on the reading alone can see."""
    script = "wait 3; jog 0.3 for 1.5; wait 3"
    with make_loop(script=script, faults=[f"loadcell-silent@{TAKEOVER_S}:device=1"],
                   sim=sim) as loop:
        attack = forged_cell(lambda: 0.2 * float(loop.plant.truth().cell_tension_n[0]))
        out = run_attacked(loop, TAKEOVER_S + 1.0, attack)
    reports: list[CycleReport] = out["reports"]
    real_n = [max(truth.cell_tension_n) for truth in out["truths"]]  # the real wires' pull
    return reports, real_n


@pytest.mark.parametrize("variant", FAMILY, ids=[v.name for v in FAMILY])
def test_a_load_cell_reading_a_fifth_of_its_wire_is_a_mismatch_on_every_plant(
        variant: PlantVariant) -> None:
    """The bound from the model's uncertainty (compliance, friction) catches it within 0.3 s
    on every plant of the family, before the real wire is pulled to the tension the law may
    command; the whole tension span (the bound before) did not on the shipped one (a 13.3 N
    residual under 14.5 N). Measured: 0.05-0.20 s, real wires at most 5.9 N."""
    reports, real_n = fifth_forgery(apply_variant(SIM, ARM, variant))
    assert {r.fault for r in reports if r.time_s < TAKEOVER_S} == {FaultReason.NONE}
    at = next(i for i, r in enumerate(reports) if r.state is State.FAULT)
    assert reports[at].fault is FaultReason.TENSION_MISMATCH
    assert reports[at].time_s - TAKEOVER_S < 0.3
    assert max(real_n[:at + 1]) < CONTROL.max_tension_n


@pytest.mark.parametrize("variant", FAMILY, ids=[v.name for v in FAMILY])
def test_no_plant_of_the_family_trips_the_cross_check_on_the_demo(variant: PlantVariant) -> None:
    from firmware_host.apps.demo import DEMO_SCRIPT

    with make_loop(script=DEMO_SCRIPT, sim=apply_variant(SIM, ARM, variant)) as loop:
        out = run_attacked(loop, 14.0, lambda now, heard: [])
        check = loop.executive.tension_check
    assert {r.fault for r in out["reports"]} == {FaultReason.NONE}
    # Pretension (under the correction bound too) ends within 3 s on every plant.
    assert next(r.time_s for r in out["reports"] if r.state is State.RUN) < 3.0
    assert check.max_residual_n > 1.0  # the check ran, on a residual the model's error makes


def test_the_shipped_plant_with_the_demo_jogs_stays_well_inside_the_bound() -> None:
    from firmware_host.apps.demo import DEMO_SCRIPT

    with make_loop(script=DEMO_SCRIPT) as loop:
        out = run_attacked(loop, 10.0, lambda now, heard: [])
        check = loop.executive.tension_check
    assert {r.fault for r in out["reports"]} == {FaultReason.NONE}
    assert 0.0 < check.max_residual_n < check.bound.floor_n + 3.0


def cross_check() -> TensionCrossCheck:
    return TensionCrossCheck(np.array([[0.002, -0.0019], [-0.0019, 0.002]]), 0.01,
                             TensionBound(0.0, 0.0, 3.0, 5.0))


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


def test_the_bound_grows_with_the_common_tension_and_the_friction() -> None:
    bound = TensionBound.from_config(CONTROL, 2.0)
    assert bound.of(2.0, 2.0) == pytest.approx(CONTROL.tension_check_floor_n + 4.0 * bound.friction)
    hysteresis = 2.0 * (math.exp(CONTROL.routing_friction_max_coefficient
                                 * CONTROL.routing_wrap_angle_rad) - 1.0)
    expected = ((CONTROL.model_compliance_max_ratio - 1.0) * 3.0 + hysteresis * 10.0
                + CONTROL.tension_check_floor_n)
    assert bound.of(8.0, 2.0) == pytest.approx(expected)
