"""The slack-wire bound: the tension step of a tip weight at fixed pulleys, and the
pretension that keeps every wire above min_tension_n (controller.slack_margin)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.config import ArmConfig, ConfigError
from controller.control_config import ControlConfig
from controller.control_law import TensionController
from controller.forward import forward_statics
from controller.inverse import InverseStatics
from controller.kinematics import pulley_reel_in_m, wire_length_change_m
from controller.slack_margin import (
    law_pretension_n,
    required_pretension_n,
    slack_margin,
    tension_per_tip_force,
)
from controller.statics import NO_LOAD, TipLoad

ARM = ArmConfig()
WEIGHT_N = 0.020 * ARM.gravity_m_per_s2


def _reel_in(tensions: np.ndarray, load: TipLoad, theta_start: np.ndarray) -> np.ndarray:
    theta = forward_statics(ARM, tensions, load, theta_start).theta_rad
    return pulley_reel_in_m(wire_length_change_m(theta, ARM), tensions, ARM)


def _tensions_at_fixed_pulleys(tensions: np.ndarray, load: TipLoad,
                               theta_start: np.ndarray) -> np.ndarray:
    """The tensions that keep both reel-ins where they were unloaded, with `load` hung:
    Newton on the full nonlinear statics with a finite-difference Jacobian."""
    goal = _reel_in(tensions, NO_LOAD, theta_start)
    current = tensions.copy()
    for _ in range(8):
        residual = _reel_in(current, load, theta_start) - goal
        jacobian = np.empty((2, 2))
        for wire in (0, 1):
            step = np.zeros(2)
            step[wire] = 1e-4
            jacobian[:, wire] = (_reel_in(current + step, load, theta_start)
                                 - _reel_in(current, load, theta_start)) / 1e-4
        current = current - np.linalg.solve(jacobian, residual)
    return current


@pytest.mark.parametrize("moment_nm", [0.0, 0.007, 0.014])
def test_tension_step_matches_the_nonlinear_statics_at_fixed_pulleys(moment_nm: float) -> None:
    inverse = InverseStatics(ARM, pretension_n=3.0, max_tension_n=15.0)
    tensions = np.array(inverse.tensions_for_moment(moment_nm))
    equilibrium = forward_statics(ARM, tensions, NO_LOAD)
    assert not equilibrium.stop_side.any()
    linear = tension_per_tip_force(inverse.model, equilibrium.theta_rad,
                                   (float(tensions[0]), float(tensions[1])), NO_LOAD,
                                   equilibrium.stop_side, ARM.gravity_direction)
    small = 0.01  # N: small enough for the linearisation to hold to a few per cent
    exact = _tensions_at_fixed_pulleys(tensions, TipLoad(0.0, -small, 0.0),
                                       equilibrium.theta_rad) - tensions
    # To 3 % of the larger (lower-wire) step on both wires.
    np.testing.assert_allclose(linear * small, exact, rtol=0.0,
                               atol=0.03 * float(np.abs(exact).max()))
    # A weight bends the arm down: the lower wire's path shortens and it loses tension.
    assert linear[1] < -1.0


def test_required_pretension_keeps_every_reachable_pose_above_min_tension() -> None:
    margin = required_pretension_n(ARM, 2.0, 15.0, 0.5, 0.020, NO_LOAD)
    # At the configured 2 N a 20 g weight takes the lower wire through zero: slack.
    at_configured = slack_margin(ARM, 2.0, 15.0, 0.5, 0.020, NO_LOAD)
    assert at_configured.worst_unload_n > 2.0
    assert at_configured.worst_wire == 1
    assert margin.required_pretension_n > 2.5
    # At Tp* the worst wire ends at min_tension_n (to the fixed point's tolerance), and no
    # heavier pretension was asked for than that needs.
    check = slack_margin(ARM, margin.required_pretension_n, 15.0, 0.5, 0.020, NO_LOAD)
    assert check.required_pretension_n == pytest.approx(margin.required_pretension_n, abs=0.02)
    # Half the weight asks for about half the extra pretension (the step is linear in it).
    half = required_pretension_n(ARM, 2.0, 15.0, 0.5, 0.010, NO_LOAD)
    assert half.worst_unload_n == pytest.approx(0.5 * margin.worst_unload_n, rel=0.05)


def test_law_holds_the_derived_pretension_only_when_enabled() -> None:
    shipped = ControlConfig()
    raised = dataclasses.replace(shipped, pretension_from_tip_load_enabled=True)
    assert TensionController(ARM, shipped).pretension_n == ARM.pretension_n
    required = required_pretension_n(ARM, ARM.pretension_n, shipped.max_tension_n,
                                     shipped.min_tension_n, shipped.max_unknown_tip_mass_kg,
                                     NO_LOAD).required_pretension_n
    law = TensionController(ARM, raised)
    assert law.pretension_n == pytest.approx(required)
    assert law.inverse.pretension_n == law.pretension_n
    # No weight to fear: the configured pretension stands.
    no_weight = dataclasses.replace(raised, max_unknown_tip_mass_kg=0.0)
    assert law_pretension_n(ARM, no_weight, NO_LOAD) == ARM.pretension_n
    # A pretension already above Tp* is kept.
    strong = dataclasses.replace(ARM, pretension_n=required + 1.0)
    assert law_pretension_n(strong, raised, NO_LOAD) == required + 1.0


def test_a_weight_no_pretension_can_hold_is_a_config_error_naming_the_key() -> None:
    heavy = dataclasses.replace(ControlConfig(), pretension_from_tip_load_enabled=True,
                                max_unknown_tip_mass_kg=0.5)
    with pytest.raises(ConfigError) as error:
        law_pretension_n(ARM, heavy, NO_LOAD)
    assert error.value.key == "max_unknown_tip_mass_kg"
    assert "max_tension_n" in str(error.value)
