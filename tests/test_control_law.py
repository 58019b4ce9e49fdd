"""The control law's interface on plain floats."""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.control_config import load_control_config
from controller.control_law import ControlInput, ControlOutput, Mode, TensionController
from controller.kinematics import pulley_reel_in_m, wire_length_change_m
from controller.tip_observer import tip_angle_from_wires
from tests.conftest import REPO

CONTROL = load_control_config(REPO / "configs" / "control.yaml")
PERIOD_S = 0.002


def _zeroed(arm: ArmConfig) -> TensionController:
    law = TensionController(arm, CONTROL)
    pretension = (law.pretension_n, law.pretension_n)
    law.update(ControlInput(Mode.PRETENSION, 0.0, pretension, True, (1.0, -1.0)), PERIOD_S)
    law.take_zero()
    return law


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
