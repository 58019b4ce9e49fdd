"""The law's model corrections: routing friction estimate, presliding spring, tip-load observer."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.control_config import load_control_config
from controller.control_law import ControlInput, Mode, TensionController
from controller.disturbance_observer import TipLoadObserver, sensitivity_at
from controller.forward import forward_statics
from controller.friction_compensation import PreslidingStiffness, RoutingFrictionEstimate
from controller.inverse import InverseStatics, Target
from controller.statics import TipLoad
from tests.conftest import REPO

CONTROL = load_control_config(REPO / "configs" / "control.yaml")
MU, WRAP, SLIDE = 0.05, math.pi / 2, 5e-5


def test_friction_ratio_follows_the_capstan_law_and_turns_round_over_the_presliding_travel(
) -> None:
    estimate = RoutingFrictionEstimate(MU, WRAP, SLIDE)
    capstan = math.exp(MU * WRAP)
    for _ in range(100):
        estimate.update((1e-5, -1e-5))  # wire 1 reels in, wire 2 pays out (20 lengths)
    assert estimate.ratio == pytest.approx((1 / capstan, capstan), abs=1e-8)
    held = estimate.update((0.0, 0.0))
    assert held == estimate.ratio  # standing still keeps the friction (stiction)
    estimate.update((-SLIDE, 0.0))  # one presliding length back: 1 - 1/e of the way round
    expected = capstan + (1 / capstan - capstan) * math.exp(-1.0)
    assert estimate.ratio[0] == pytest.approx(expected)
    assert RoutingFrictionEstimate(0.0, WRAP, SLIDE).update((1e-3, -1e-3)) == (1.0, 1.0)


def test_the_presliding_spring_is_stiff_after_a_reversal_and_gone_once_the_wire_slides() -> None:
    spring = PreslidingStiffness(MU, WRAP, SLIDE)
    for _ in range(100):
        spring.update((1e-5, 1e-5))
    # Slid 20 presliding lengths: what is left of the spring is e^-20 of it.
    assert spring.stiffness_n_per_m((4.0, 2.0)) == pytest.approx((0.0, 0.0), abs=1e-4)
    spring.update((-1e-7, 1e-5))  # wire 1 reverses
    reversed_n_per_m, sliding = spring.stiffness_n_per_m((4.0, 2.0))
    band = math.exp(MU * WRAP) - math.exp(-MU * WRAP)
    assert reversed_n_per_m == pytest.approx(4.0 * band / SLIDE, rel=0.01) and sliding < 1e-4


def test_the_pi_acts_on_the_compliance_with_the_presliding_spring_in_series(
        arm: ArmConfig) -> None:
    law = TensionController(arm, CONTROL)
    correction = law._correction
    error = (0.2, -0.1)
    assert correction.presliding_error(error, (3.0, 2.0)) == error  # nothing reversed yet
    for _ in range(50):
        correction.observe_command((1e-3, 1e-3), arm.pulley_radius_m)
    correction.observe_command((-1e-6, -1e-6), arm.pulley_radius_m)  # both reverse
    scaled = correction.presliding_error(error, (3.0, 2.0))
    # C_eff = C (I + K C)^-1, so C y must equal C_eff e: check against the matrix formula.
    compliance = law.compliance_m_per_n
    stiffness = np.diag(correction.presliding.stiffness_n_per_m((3.0, 2.0)))
    effective = compliance @ np.linalg.inv(np.eye(2) + stiffness @ compliance)
    assert np.allclose(compliance @ np.array(scaled), effective @ np.array(error), rtol=1e-9)
    assert abs(scaled[0]) < 0.2 * abs(error[0])  # the stuck wire gets a fraction of the step


@pytest.mark.parametrize(("angle", "force"), [(-0.5, 0.0), (0.6, -0.1), (0.9, -0.15)])
def test_sensitivities_match_finite_differences_of_the_statics(arm: ArmConfig, angle: float,
                                                               force: float) -> None:
    inverse = InverseStatics(arm)
    load = TipLoad(0.0, force, 0.0)
    solution = inverse.solve(Target.tip_angle(angle), load)
    tension = (float(solution.tension_n[0]), float(solution.tension_n[1]))
    sensitivity = sensitivity_at(inverse.model, solution.theta_rad, tension, load,
                                 solution.stop_side)

    def tip(t1: float, t2: float, fey: float) -> float:
        return float(forward_statics(inverse.model, (t1, t2), TipLoad(0.0, fey, 0.0),
                                     solution.theta_rad).theta_rad.sum())

    step = 1e-4
    per_t1 = (tip(tension[0] + step, tension[1], force)
              - tip(tension[0] - step, tension[1], force)) / (2 * step)
    per_force = (tip(*tension, force + step) - tip(*tension, force - step)) / (2 * step)
    assert sensitivity.tip_per_tension[0] == pytest.approx(per_t1, rel=1e-4)
    assert sensitivity.tip_per_force == pytest.approx(per_force, rel=1e-4)


def test_the_observer_finds_an_unknown_tip_weight_from_the_wire_angle(arm: ArmConfig) -> None:
    """A model-true plant with a 10 g weight the model does not know: the wires read the tip
    angle of the real load at the tensions asked; the estimate converges on the weight."""
    inverse = InverseStatics(arm)
    weight = TipLoad(0.0, -0.098, 0.0)
    reference = inverse.solve(Target.tip_angle(0.2))
    tension = (float(reference.tension_n[0]), float(reference.tension_n[1]))
    observer = TipLoadObserver(8.0, 0.5, 1.0)
    load = TipLoad(0.0, 0.0, 0.0)
    for _ in range(120):
        solution = inverse.solve(Target.tip_angle(0.2), load)
        tension = (float(solution.tension_n[0]), float(solution.tension_n[1]))
        wire_tip = float(forward_statics(inverse.model, tension, weight,
                                         solution.theta_rad).theta_rad.sum())
        sensitivity = sensitivity_at(inverse.model, solution.theta_rad, tension, load,
                                     solution.stop_side)
        force = observer.update(wire_tip, tension, solution, tension, sensitivity, 0.002)
        load = TipLoad(0.0, force, 0.0)
    assert force == pytest.approx(weight.fey_n, abs=1e-3)
    held = observer.update(math.nan, tension, solution, tension, sensitivity, 0.002)
    assert held == force  # no estimate: the force is held


def test_friction_compensation_asks_the_cells_for_the_arm_tension_over_the_ratio(
        arm: ArmConfig) -> None:
    law = TensionController(arm, dataclasses.replace(CONTROL, feedback_enabled=False))
    pretension = (law.pretension_n, law.pretension_n)
    law.update(ControlInput(Mode.PRETENSION, 0.0, pretension, True, (1.0, -1.0)), 0.002)
    law.take_zero()
    target = law.reference_tip_angle_rad
    for step in range(400):  # bend up: wire 1 reels in, wire 2 pays out
        output = law.update(ControlInput(Mode.TRACK, target + 0.001 * step, pretension, True,
                                         (1.0, -1.0)), 0.002)
    solution = law._solution
    assert solution is not None
    ratio1, ratio2 = law._correction.friction.ratio
    capstan = math.exp(CONTROL.routing_friction_coefficient * CONTROL.routing_wrap_angle_rad)
    assert ratio1 == pytest.approx(1 / capstan) and ratio2 == pytest.approx(capstan)
    assert output.desired_tension_n[0] == pytest.approx(solution.tension_n[0] * capstan)
    assert output.desired_tension_n[1] == pytest.approx(
        max(solution.tension_n[1] / capstan, CONTROL.min_tension_n))


def test_a_measured_zero_pose_takes_no_offset_from_the_friction_identification(
        arm: ArmConfig) -> None:
    # The estimate's offset eps * h is how the statics' zero pose moves with mu's error; a
    # measured zero pose is where the arm stood whatever mu is, so eps must not move it.
    unanchored = dataclasses.replace(CONTROL, zero_pose_anchor_enabled=False)
    offsets = []
    for measured in (None, TensionController(arm, unanchored).reference_tip_angle_rad):
        law = TensionController(arm, dataclasses.replace(unanchored,
                                                         zero_pose_tip_angle_rad=measured))
        for _ in range(50):  # wire 1 above the pretension pays out, wire 2 reels in
            law.update(ControlInput(Mode.PRETENSION, 0.0, (2.5, 1.5), True, (1.0, -1.0)), 0.002)
        law.take_zero()
        law._correction.friction_scale.scale = 0.5  # mu learnt 1.5x the configured one
        offsets.append(law._correction.zero_offset_rad)
    statics_zero, measured_zero = offsets
    assert abs(statics_zero) > 1e-3
    assert measured_zero == 0.0
