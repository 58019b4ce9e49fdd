"""The plant's arm and wires against the controller's statics model."""

from __future__ import annotations

import dataclasses

import numpy as np

from controller.forward import forward_statics
from controller.kinematics import wire_length_change_m
from controller.statics import NO_LOAD, TipLoad
from sim.config import TRUTH_ARM, FrictionSimConfig
from sim.equilibrium import CoupledArm, wire_stiffness_n_per_m
from sim.friction import RoutingFriction

ONES = np.ones(2)


def test_stiff_wires_reproduce_forward_statics_at_the_same_tensions():
    stiff = 1e9
    arm = CoupledArm(TRUTH_ARM, np.full(2, stiff), np.zeros(2))
    load = TipLoad(fey_n=-0.3)
    for tensions in ([6.0, 2.0], [2.0, 9.0], [11.0, 2.0]):
        expected = forward_statics(TRUTH_ARM, tensions, load)
        # The pulleys where the kinematics put them for that shape and those tensions.
        reel_in = -wire_length_change_m(expected.theta_rad, TRUTH_ARM) + np.array(tensions) / stiff
        got = arm.solve(reel_in, ONES, load, np.zeros(TRUTH_ARM.link_count))
        assert got.converged
        np.testing.assert_allclose(got.theta_rad, expected.theta_rad, atol=1e-7)
        np.testing.assert_allclose(got.spring_tension_n, tensions, rtol=1e-4)


def test_plant_equilibrium_is_the_statics_equilibrium_at_its_own_tensions():
    k = wire_stiffness_n_per_m(TRUTH_ARM, 2e-5)
    arm = CoupledArm(TRUTH_ARM, np.full(2, k), np.array([0.0005, 0.0002]))
    got = arm.solve(np.array([0.003, 0.0]), ONES, NO_LOAD, np.zeros(TRUTH_ARM.link_count))
    assert got.spring_tension_n.min() > 1.0  # both wires taut: a coupled case
    expected = forward_statics(TRUTH_ARM, got.arm_tension_n, NO_LOAD)
    np.testing.assert_allclose(got.theta_rad, expected.theta_rad, atol=1e-9)
    # The tensions follow from the stretch: T = k (s + dP - slack).
    stretch = np.array([0.003, 0.0]) + wire_length_change_m(got.theta_rad, TRUTH_ARM) - [
        0.0005, 0.0002]
    np.testing.assert_allclose(got.spring_tension_n, k * stretch, rtol=1e-9)


def test_a_slack_wire_carries_nothing_and_the_arm_follows_the_other_and_gravity():
    k = wire_stiffness_n_per_m(TRUTH_ARM, 2e-5)
    arm = CoupledArm(TRUTH_ARM, np.full(2, k), np.array([0.0, 0.05]))  # wire 2: 5 cm slack
    got = arm.solve(np.array([0.002, 0.0]), ONES, NO_LOAD, np.zeros(TRUTH_ARM.link_count))
    assert got.spring_tension_n[1] == 0.0
    assert got.stretch_m[1] < 0.0
    assert got.spring_tension_n[0] > 1.0
    expected = forward_statics(TRUTH_ARM, [got.spring_tension_n[0], 0.0])
    np.testing.assert_allclose(got.theta_rad, expected.theta_rad, atol=1e-9)
    # Both slack: the arm hangs under gravity alone.
    limp = arm.solve(np.array([-0.01, -0.01]), ONES, NO_LOAD, got.theta_rad)
    np.testing.assert_array_equal(limp.spring_tension_n, [0.0, 0.0])
    np.testing.assert_allclose(limp.theta_rad, forward_statics(TRUTH_ARM, [0, 0]).theta_rad,
                               atol=1e-9)
    assert limp.theta_rad.sum() < -0.05  # it sags


def test_warm_started_steps_converge_in_a_few_iterations_without_jumps():
    """Quasi-static stepping: a tip weight ramped up in small steps moves the shape a little
    each step, and each warm-started solve needs only a few Newton iterations."""
    k = wire_stiffness_n_per_m(TRUTH_ARM, 2e-5)
    arm = CoupledArm(TRUTH_ARM, np.full(2, k), np.zeros(2))
    reel_in = np.array([0.003, -0.002])
    cold = arm.solve(reel_in, ONES, NO_LOAD, np.zeros(TRUTH_ARM.link_count))
    previous = cold.theta_rad
    for weight in np.linspace(0.0, 1.0, 41)[1:]:
        step = arm.solve(reel_in, ONES, TipLoad(fey_n=-weight), previous)
        assert step.converged
        assert step.iterations <= 8  # a stop engaging costs an iteration or two
        assert np.max(np.abs(step.theta_rad - previous)) < 0.05
        previous = step.theta_rad
    assert previous[0] < cold.theta_rad[0]  # the weight pulled the first joint down


def test_friction_ratio_follows_the_direction_of_motion_with_stiction():
    friction = RoutingFriction(FrictionSimConfig(coefficient=0.1, wrap_angle_rad=(3.0, 3.0),
                                                 presliding_m=1e-4))
    capstan = np.exp(0.3)
    for _ in range(50):
        friction.update(np.array([1e-4, -1e-4]))  # wire 1 reeled in, wire 2 paid out
    np.testing.assert_allclose(friction.ratio, [1 / capstan, capstan], rtol=1e-6)
    held = friction.update(np.zeros(2)).copy()
    np.testing.assert_allclose(held, [1 / capstan, capstan], rtol=1e-6)  # stiction holds
    small = friction.update(np.array([-1e-6, 0.0]))  # a tiny reversal barely moves it
    assert abs(small[0] - 1 / capstan) < 0.02 * (capstan - 1 / capstan)


def test_friction_off_has_no_ratio():
    friction = RoutingFriction(dataclasses.replace(FrictionSimConfig(), enabled=False))
    np.testing.assert_array_equal(friction.update(np.array([1e-3, -1e-3])), ONES)
