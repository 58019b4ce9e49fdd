"""The zero pose checked by the wires since both got taut, and the routing mu learnt online."""

from __future__ import annotations

import dataclasses
import math

import pytest

from controller.config import ArmConfig, load_arm_config
from controller.control_config import load_control_config
from controller.control_law import ControlInput, Mode, TensionController
from controller.forward import forward_statics
from controller.friction_identification import FrictionScaleEstimate
from controller.statics import StaticsModel, TipLoad
from controller.zero_pose import WireSnapshot, anchored_zero, path_difference_m
from drivers import load_bus_config
from firmware_host.apps.demo import DemoSettings, run_demo
from firmware_host.core.state_machine import State
from sim.config import load_sim_config
from sim.variants import apply_variant, variant_by_name
from tests.conftest import REPO

CONTROL = load_control_config(REPO / "configs" / "control.yaml")


def test_the_anchored_zero_finds_a_weight_hung_after_both_wires_got_taut(arm: ArmConfig) -> None:
    """A model-true arm: taut at low tensions with no weight, then 15 g hung and the tensions
    ramped. The wires' measured path change gives back the weight and the loaded shape."""
    model = StaticsModel(arm)
    weight = TipLoad(0.0, -0.147, 0.0)
    engaged_tension, zero_tension = (1.2, 0.6), (2.0, 2.0)
    engaged = forward_statics(model, engaged_tension).theta_rad
    loaded = forward_statics(model, zero_tension, weight, engaged).theta_rad
    change = (path_difference_m(loaded, arm.wire_spacing_m)
              - path_difference_m(engaged, arm.wire_spacing_m))
    snapshot_engaged = WireSnapshot((0.0, 0.0), engaged_tension, engaged_tension)
    snapshot_zero = WireSnapshot((0.0, 0.0), zero_tension, zero_tension)
    zero = anchored_zero(model, TipLoad(), snapshot_engaged, snapshot_zero, change, engaged,
                         0.5)
    assert zero is not None
    assert zero.force_n == pytest.approx(weight.fey_n, abs=1e-3)
    assert float(zero.theta_rad.sum()) == pytest.approx(float(loaded.sum()), abs=1e-3)
    # No change beyond what the statics predict: no weight.
    unloaded = forward_statics(model, zero_tension, TipLoad(), engaged).theta_rad
    change = (path_difference_m(unloaded, arm.wire_spacing_m)
              - path_difference_m(engaged, arm.wire_spacing_m))
    zero = anchored_zero(model, TipLoad(), snapshot_engaged, snapshot_zero, change, engaged, 0.5)
    assert zero is not None and abs(zero.force_n) < 1e-3


def _identify(true_scale: float, hang_at_s: float | None = None) -> FrictionScaleEstimate:
    """A reversal every second; the observer (8 Hz) absorbs the slow part of the residual
    eps_err (g - h) + a weight's step, as the law's does."""
    dt, rate = 0.002, 2 * math.pi * 8.0
    estimate = FrictionScaleEstimate(rate, 0.002, dt)
    force_rad = 0.0
    direction = 1.0
    for cycle in range(int(8.0 / dt)):
        time_s = cycle * dt
        if cycle % 500 == 0:
            direction = -direction
        ratio = (math.exp(0.063 * direction), math.exp(-0.063 * direction))
        arm_tension = (3.0, 2.0)
        tip_per_tension = (0.25, -0.25)
        regressor = (tip_per_tension[0] * arm_tension[0] * math.log(ratio[0])
                     + tip_per_tension[1] * arm_tension[1] * math.log(ratio[1]))
        weight_rad = 0.4 if hang_at_s is not None and time_s >= hang_at_s else 0.0
        residual = (true_scale - estimate.scale) * regressor + weight_rad - force_rad
        force_rad += rate * dt * residual
        estimate.update(residual, tip_per_tension, arm_tension, ratio, dt)
    return estimate


def test_the_friction_scale_is_learnt_at_reversals_and_a_hung_weight_does_not_teach_it(
) -> None:
    assert _identify(0.6).scale == pytest.approx(0.6, abs=0.03)
    assert _identify(-0.3).scale == pytest.approx(-0.3, abs=0.03)
    # A 0.4 rad weight hung in the very cycle of a reversal: a load event, not friction.
    assert _identify(0.6, hang_at_s=4.0).scale == pytest.approx(0.6, abs=0.05)
    still = FrictionScaleEstimate(50.0, 0.002, 0.002)
    for _ in range(1000):  # a hold: no regressor change, nothing learnt whatever the residual
        still.update(0.003, (0.25, -0.25), (3.0, 2.0), (1.06, 0.94), 0.002)
    assert still.scale == 0.0


@pytest.mark.parametrize("measured_zero", [False, True])
def test_a_weight_hung_during_pretension_is_in_the_zero_pose(measured_zero: bool) -> None:
    """stiff-wide-rigid hangs 20 g at 1.0 s, during the pretension ramp: the estimate stood
    0.59 rad off the truth for the whole run when the zero came from the statics alone, and
    0.62 rad with a zero pose measured unloaded (as `wirearm calibrate` measures it)."""
    arm = load_arm_config(REPO / "configs" / "arm.yaml")
    sim = apply_variant(load_sim_config(REPO / "configs" / "sim.yaml"), arm,
                        variant_by_name("stiff-wide-rigid"))
    control = CONTROL
    if measured_zero:  # the unloaded arm's pose (-0.40 rad on this plant), as a protractor read it
        control = dataclasses.replace(CONTROL, zero_pose_tip_angle_rad=math.radians(-23.0))
    settings = DemoSettings(duration_s=2.2, lockstep=True, script="wait 3.0", tip_weight=None)
    result = run_demo(settings, arm, control, load_bus_config(REPO / "configs" / "bus.yaml"),
                      sim)
    running = [s for s in result.samples if s.state is State.RUN]
    assert running, "never reached RUN"
    assert max(abs(s.estimate_rad - s.truth_rad) for s in running) < 0.15


def test_a_load_step_holds_the_tension_integrator_and_friction_sized_residuals_do_not(
        arm: ArmConfig) -> None:
    estimate = FrictionScaleEstimate(50.0, 0.002, 0.002)
    ratio, tension, per_tension = (1.06, 0.94), (3.0, 2.0), (0.25, -0.25)
    estimate.update(0.0, per_tension, tension, ratio, 0.002)
    estimate.update(0.02, per_tension, tension, ratio, 0.002)  # a move start's transient
    assert not estimate.load_event
    estimate.update(0.4, per_tension, tension, ratio, 0.002)  # a weight hung at once
    assert estimate.load_event
    law = TensionController(arm, CONTROL)
    feedback = law._pi
    inputs = ControlInput(Mode.TRACK, 0.0, (2.0, 2.0), True, (0.0, 0.0))
    # The hold is on the differential reel-in (it steers the arm); the common one acts.
    feedback.step((2.5, 1.5), inputs, 0.002, 0.5, take_up_slack=True, hold_integral=True)
    held1, held2 = feedback.integral_rad
    assert held1 == held2
    feedback.step((2.5, 1.5), inputs, 0.002, 0.5, take_up_slack=True)
    moved1, moved2 = feedback.integral_rad
    assert moved1 - moved2 > 0.0
