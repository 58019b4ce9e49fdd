"""The control law's interface on plain floats, and its tip loop at the reach limits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.config import ArmConfig, ConfigError
from controller.control_config import ControlConfig, load_control_config
from controller.control_law import ControlInput, ControlOutput, Mode, TensionController
from controller.kinematics import pulley_reel_in_m, wire_length_change_m
from controller.tip_observer import tip_angle_from_wires
from tests.conftest import REPO

CONTROL = load_control_config(REPO / "configs" / "control.yaml")
# The original law with its slow tip loop (the load observer replaces it when on).
TIP_LOOP = dataclasses.replace(CONTROL, load_observer_enabled=False,
                               friction_compensation_enabled=False,
                               tension_gain_schedule_enabled=False,
                               presliding_gain_enabled=False, slack_take_up_rad_s=0.0)
PERIOD_S = 0.002


def _zeroed(arm: ArmConfig, control: ControlConfig = CONTROL) -> TensionController:
    law = TensionController(arm, control)
    pretension = (law.pretension_n, law.pretension_n)
    law.update(ControlInput(Mode.PRETENSION, 0.0, pretension, True, (1.0, -1.0)), PERIOD_S)
    law.take_zero()
    return law


def _track(law: TensionController, target: float) -> ControlOutput:
    pretension = (law.pretension_n, law.pretension_n)
    return law.update(ControlInput(Mode.TRACK, target, pretension, True, (1.0, -1.0)), PERIOD_S)


def _floats(output: ControlOutput) -> list[object]:
    return [*output.pulley_command_rad, *output.pulley_velocity_rad_s,
            *output.desired_tension_n, *output.feedforward_rad, *output.correction_rad]


@pytest.mark.parametrize("mode", list(Mode))
def test_outputs_are_python_floats_whatever_number_type_comes_in(arm: ArmConfig,
                                                                 mode: Mode) -> None:
    law = _zeroed(arm)
    # Integers and numpy scalars, as a driver or a script may hand them over.
    inputs = ControlInput(mode, np.float64(0.1), (2, np.float64(2.1)), True,
                          (1, np.float64(-1.0)))
    for _ in range(3):
        output = law.update(inputs, PERIOD_S)
        assert all(type(value) is float for value in _floats(output)), output
    fresh = TensionController(arm, CONTROL)
    fresh.update(ControlInput(Mode.HOLD, 0.0, (2, 2), True, (1, -1)), PERIOD_S)
    assert fresh.last_command_rad == (1.0, -1.0)
    assert all(type(value) is float for value in fresh.last_command_rad)


def test_pulley_zero_is_an_array_the_caller_cannot_change_under_the_law(arm: ArmConfig) -> None:
    law = TensionController(arm, CONTROL)
    assert law.pulley_zero_rad is None and not law.zeroed
    law = _zeroed(arm)
    zero = law.pulley_zero_rad
    assert zero is not None and zero.shape == (2,) and zero.tolist() == [1.0, -1.0]
    zero += 1.0
    assert law.pulley_zero_rad is not None and law.pulley_zero_rad.tolist() == [1.0, -1.0]
    law.reset()
    assert law.pulley_zero_rad is None


def test_tip_estimate_takes_pairs_as_tuples_or_arrays(arm: ArmConfig) -> None:
    theta = np.linspace(-0.1, 0.2, arm.link_count)
    tension = np.array([3.0, 2.0])
    reel_in = pulley_reel_in_m(wire_length_change_m(theta, arm), tension, arm)
    from_arrays = tip_angle_from_wires(reel_in, tension, theta, arm)
    from_tuples = tip_angle_from_wires((float(reel_in[0]), float(reel_in[1])), (3.0, 2.0),
                                       theta, arm)
    assert from_tuples == from_arrays
    assert from_arrays == pytest.approx(float(theta.sum()), abs=1e-12)  # exact shape given


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_pushing_past_the_reach_does_not_wind_up_the_tip_loop(arm: ArmConfig,
                                                              side: float) -> None:
    law = _zeroed(arm, TIP_LOOP)
    low, high = law.reachable_tip_angle_rad
    limit = high if side > 0 else low
    # The wires keep reading the reference shape: the estimate disagrees with the target by
    # ~1.9 rad for 4 s, long enough to saturate an integrator that is not held.
    for _ in range(2000):
        output = _track(law, 5.0 * side)
    assert output.target_tip_angle_rad == limit
    assert output.model_tip_angle_rad == pytest.approx(limit, abs=1e-6)
    # Back inside the range, the model goes where it is asked, not where a wound-up
    # correction would push it (up to 0.8 rad further).
    inside = limit - 0.5 * side
    output = _track(law, inside)
    assert math.isclose(output.model_tip_angle_rad, inside, abs_tol=0.05), output


def test_at_the_reach_limit_the_tip_loop_still_backs_off_a_tip_beyond_it(arm: ArmConfig) -> None:
    """Held at the limit, the model cannot push further out; but when the wires say the real
    tip is past the limit, the outer loop must pull the model target back inside."""
    law = _zeroed(arm, TIP_LOOP)
    _, high = law.reachable_tip_angle_rad
    output = _track(law, high)

    def cycle(offset_rad: float) -> ControlOutput:
        # An ideal plant: tensions as asked, pulleys where commanded (plus an offset).
        command = law.last_command_rad
        assert command is not None
        measured = (command[0] + offset_rad, command[1] - offset_rad)
        return law.update(ControlInput(Mode.TRACK, high, output.desired_tension_n, True,
                                       measured), PERIOD_S)

    for _ in range(3000):
        output = cycle(0.0)
    assert output.model_tip_angle_rad == pytest.approx(high, abs=1e-3)
    # Wire 1 measured reeled in further, wire 2 paid out: the real tip is above the model's.
    for _ in range(3000):
        output = cycle(0.02)
    assert law.tip_estimate_rad > high
    assert output.model_tip_angle_rad < high - 0.01


def test_a_measured_zero_pose_moves_the_reference_to_it(arm: ArmConfig) -> None:
    default = TensionController(arm, CONTROL)
    measured_rad = default.reference_tip_angle_rad + 0.1
    calibrated = dataclasses.replace(CONTROL, zero_pose_tip_angle_rad=measured_rad)
    law = TensionController(arm, calibrated)
    assert law.reference_tip_angle_rad == pytest.approx(measured_rad, abs=1e-6)
    law.update(ControlInput(Mode.PRETENSION, 0.0, (2.0, 2.0), True, (1.0, -1.0)), PERIOD_S)
    law.take_zero()
    # At the zero, with both wires at the pretension, the pulleys read exactly the measured pose.
    pretension = (law.pretension_n, law.pretension_n)
    output = law.update(ControlInput(Mode.TRACK, measured_rad, pretension, True, (1.0, -1.0)),
                        PERIOD_S)
    assert output.estimated_tip_angle_rad == pytest.approx(measured_rad, abs=1e-3)
    zeroed = _zeroed(arm)
    uncalibrated = _track(zeroed, measured_rad)
    assert uncalibrated.estimated_tip_angle_rad == pytest.approx(
        default.reference_tip_angle_rad, abs=1e-3)


def test_an_unreachable_zero_pose_is_one_config_error(arm: ArmConfig) -> None:
    with pytest.raises(ConfigError, match=r"zero_pose_tip_angle_rad = 3\.0: must be a tip angle"):
        TensionController(arm, dataclasses.replace(CONTROL, zero_pose_tip_angle_rad=3.0))


def test_a_non_finite_command_raises_and_leaves_the_last_command_to_hold(
        arm: ArmConfig) -> None:
    law = TensionController(arm, CONTROL)
    with pytest.raises(ValueError, match="finite"):  # nothing finite to hold yet
        law.update(ControlInput(Mode.HOLD, 0.0, (2.0, 2.0), True, (math.nan, 0.0)), PERIOD_S)
    assert not law.has_command
    zeroed = _zeroed(arm)
    held = zeroed.last_command_rad
    target = zeroed.reference_tip_angle_rad
    with pytest.raises(ValueError, match="not finite"):  # a NaN tension poisons the PI
        zeroed.update(ControlInput(Mode.TRACK, target, (math.nan, 2.0), True, (1.0, -1.0)),
                      PERIOD_S)
    assert zeroed.last_command_rad == held and held is not None and all(map(math.isfinite, held))
