"""The series-compliance estimate and how the tension PI uses it (controller.wire_stretch)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from controller.config import ArmConfig
from controller.control_config import load_control_config
from controller.control_law import ControlInput, Mode, TensionController
from controller.control_types import Pair
from controller.inverse import Target
from controller.tension_feedback import TensionFeedback
from controller.wire_stretch import MIN_EXCITATION_N, SeriesComplianceEstimate
from tests.conftest import REPO

CONTROL = load_control_config(REPO / "configs" / "control.yaml")
WIRE_M_PER_N = 1.27e-5
ZERO_N = (2.0, 2.0)


def _feed(estimate: SeriesComplianceEstimate, series_m_per_n: float, cycles: int = 3000,
          seed: int = 0) -> None:
    """Reel-ins of a wire with `series_m_per_n` in series, tensions ramping up and down (a
    jog's tension changes), the model's reel-ins at tensions 0.3 N off, 1 um encoder noise."""
    rng = np.random.default_rng(seed)
    for cycle in range(cycles):
        pull = 4.0 * abs(math.sin(cycle / 400.0))
        tension = (ZERO_N[0] + pull, ZERO_N[1] + 0.2 * pull)
        model_tension = (tension[0] + 0.3, tension[1] - 0.3)
        model = (1e-3 * pull, -1e-3 * pull)  # the path part, whatever it is
        measured = tuple(model[j] + WIRE_M_PER_N * (tension[j] - model_tension[j])
                         + series_m_per_n * (tension[j] - ZERO_N[j])
                         + 1e-6 * rng.standard_normal() for j in (0, 1))
        estimate.update((measured[0], measured[1]), model, model_tension, tension)


def test_the_estimate_finds_the_series_compliance_of_the_wire() -> None:
    for series in (1.0e-5, 2.0e-5, 3.5e-5):
        estimate = SeriesComplianceEstimate(CONTROL, WIRE_M_PER_N)
        estimate.take_zero(ZERO_N)
        _feed(estimate, series)
        assert abs(estimate.compliance_m_per_n - series) < 0.03 * series


def test_the_estimate_stays_within_its_bound_and_never_goes_negative() -> None:
    estimate = SeriesComplianceEstimate(CONTROL, WIRE_M_PER_N)
    estimate.take_zero(ZERO_N)
    _feed(estimate, 1e-3)  # a cell reading a fraction of its wire looks like this
    assert estimate.compliance_m_per_n == CONTROL.series_compliance_max_m_per_n
    estimate.reset()
    estimate.take_zero(ZERO_N)
    _feed(estimate, -2e-5)
    assert estimate.compliance_m_per_n == 0.0


def test_nothing_is_learnt_before_the_zero_below_the_excitation_or_when_off() -> None:
    estimate = SeriesComplianceEstimate(CONTROL, WIRE_M_PER_N)
    _feed(estimate, 2e-5)  # no zero yet
    assert estimate.compliance_m_per_n == 0.0
    assert estimate.stretch_m((5.0, 2.0)) == (0.0, 0.0)
    estimate.take_zero(ZERO_N)
    small = 0.4 * MIN_EXCITATION_N
    for _ in range(100):
        estimate.update((1e-4, 1e-4), (0.0, 0.0), (2.0, 2.0), (2.0 + small, 2.0))
    assert estimate.compliance_m_per_n == 0.0
    off = SeriesComplianceEstimate(
        dataclasses.replace(CONTROL, series_compliance_estimate_enabled=False), WIRE_M_PER_N)
    off.take_zero(ZERO_N)
    _feed(off, 2e-5)
    assert off.compliance_m_per_n == 0.0


def _feedback(arm: ArmConfig) -> tuple[TensionController, TensionFeedback]:
    law = TensionController(arm, CONTROL)
    return law, law._pi  # the law's own PI, with its gains and correction set up


def _one_step(pi: TensionFeedback, error_n: Pair, tracking: bool = True,
              hold: bool = False) -> Pair:
    pi.reset_integral()
    pi.filtered_tension_n = None  # the filter starts at the reading: no lag in one step
    measured = (ZERO_N[0] - error_n[0], ZERO_N[1] - error_n[1])
    inputs = ControlInput(Mode.TRACK, 0.0, measured, True, (0.0, 0.0))
    return pi.step(ZERO_N, inputs, 0.002, 0.5, take_up_slack=tracking, hold_integral=hold)


def test_the_gains_and_the_feedforward_take_the_estimated_stretch(arm: ArmConfig) -> None:
    law, pi = _feedback(arm)
    pi.stretch.take_zero(ZERO_N)
    before = _one_step(pi, (0.1, 0.1))
    _feed(pi.stretch, 2.0 * WIRE_M_PER_N)
    assert pi.stretch.compliance_m_per_n > 1.9 * WIRE_M_PER_N
    solution = law.inverse.solve(Target.tip_angle(law.reference_tip_angle_rad), law.load)
    model_tension = solution.tension_n.tolist()
    reel_in = solution.pulley_reel_in_m.tolist()
    tension = (6.0, 2.8)  # one more consistent cycle: the gains follow
    series = pi.stretch.compliance_m_per_n
    pi.filtered_tension_n = tension
    pi.observe_stretch(tuple(reel_in[j] + WIRE_M_PER_N * (tension[j] - model_tension[j])
                             + series * (tension[j] - ZERO_N[j]) for j in (0, 1)), solution)
    assert pi._series_m_per_n == pi.stretch.compliance_m_per_n
    # A common-mode error moves both pulleys by C + c_x, not C: three times as far here.
    after = _one_step(pi, (0.1, 0.1))
    common_ratio = (after[0] + after[1]) / (before[0] + before[1])
    model_common = law.compliance_m_per_n.sum() / 2.0
    expected = (model_common + pi.stretch.compliance_m_per_n) / model_common
    assert abs(common_ratio - expected) < 0.02 * expected
    # Tracking, the stretch at the desired tensions is fed forward (c_x dT / r) ...
    tracking = pi.step((5.0, 2.0), ControlInput(Mode.TRACK, 0.0, (5.0, 2.0), True, (0.0, 0.0)),
                       0.002, 0.5, take_up_slack=True)
    radius = arm.pulley_radius_m
    stretch = pi.stretch.compliance_m_per_n * 3.0 / radius
    assert abs(tracking[0] - pi.integral_rad[0] - stretch) < 1e-9
    # ... never in pretension.
    pretension = pi.step((5.0, 2.0), ControlInput(Mode.PRETENSION, 0.0, (5.0, 2.0), True,
                                                  (0.0, 0.0)), 0.002, 0.5, take_up_slack=False)
    assert abs(pretension[0] - pi.integral_rad[0]) < 1e-12


def test_a_load_event_holds_the_differential_reel_in_not_the_common_one(arm: ArmConfig) -> None:
    _, pi = _feedback(arm)
    differential = _one_step(pi, (0.1, -0.1), hold=True)
    moving = _one_step(pi, (0.1, -0.1), hold=False)
    # What is left is C's own small asymmetry (the common reel-in of a differential error).
    assert differential[0] == differential[1]
    assert abs(differential[0]) < 0.05 * abs(moving[0] - moving[1])
    common = _one_step(pi, (0.1, 0.1), hold=True)
    free = _one_step(pi, (0.1, 0.1), hold=False)
    assert common[0] == common[1] and common[0] > 0.0
    assert abs(common[0] + common[1] - free[0] - free[1]) < 1e-3 * abs(free[0] + free[1])
    held = dataclasses.replace(CONTROL, load_event_common_bandwidth_hz=0.0)
    law = TensionController(arm, held)
    assert _one_step(law._pi, (0.1, 0.1), hold=True) == (0.0, 0.0)


def test_a_new_estimate_hands_the_stretch_over_from_the_integrator_without_a_jump(
        arm: ArmConfig) -> None:
    _, pi = _feedback(arm)
    pi.stretch.take_zero(ZERO_N)
    desired = (5.0, 2.0)
    inputs = ControlInput(Mode.TRACK, 0.0, desired, True, (0.0, 0.0))  # no tension error
    pi.integral_rad = (0.006, 0.0)  # what the integrator had reeled in for the stretch
    before = pi.step(desired, inputs, 0.002, 0.5, take_up_slack=True)
    pi.stretch.compliance_m_per_n = 2.0e-5  # learnt this cycle
    after = pi.step(desired, inputs, 0.002, 0.5, take_up_slack=True)
    assert abs(after[0] - before[0]) < 1e-9 and abs(after[1] - before[1]) < 1e-9
    handed = 2.0e-5 * (desired[0] - ZERO_N[0]) / arm.pulley_radius_m
    assert abs(pi.integral_rad[0] - (0.006 - handed)) < 1e-9
