"""Forward statics: energy derivatives, Newton-Euler balance, stops, the paper's cases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.errors import ConvergenceError
from controller.forward import forward_statics, solve_equilibrium
from controller.kinematics import (
    constant_curvature_guess,
    constant_curvature_tip,
    joint_positions_m,
    paper_eq2_length_change_m,
    pulley_angle_rad,
    pulley_reel_in_m,
    tip_pose,
    wire_chord_lengths_m,
    wire_length_change_m,
    wire_length_jacobian,
)
from controller.statics import StaticsModel, TipLoad, newton_euler_residual_nm

RNG_SEED = 20261212


def _random_case(rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, float], TipLoad]:
    theta = rng.uniform(-0.24, 0.24, 9)
    tensions = (float(rng.uniform(0, 12)), float(rng.uniform(0, 12)))
    fex, fey = rng.uniform(-0.6, 0.6, 2)
    load = TipLoad(float(fex), float(fey), float(rng.uniform(-0.05, 0.05)))
    return theta, tensions, load


@pytest.mark.parametrize("wire_model", ["ideal", "chord"])
def test_gradient_and_hessian_match_finite_differences(arm: ArmConfig, wire_model: str) -> None:
    model = StaticsModel(arm, wire_model)
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        theta, tensions, load = _random_case(rng)
        gradient, hessian = model.gradient_and_hessian(theta, tensions, load)
        step = 1e-6
        eye = np.eye(theta.size)
        energy_fd = np.array([
            (model.energy(theta + step * e, tensions, load)
             - model.energy(theta - step * e, tensions, load)) / (2 * step) for e in eye])
        gradient_fd = np.array([
            (model.gradient(theta + step * e, tensions, load)
             - model.gradient(theta - step * e, tensions, load)) / (2 * step) for e in eye])
        assert np.allclose(gradient, energy_fd, atol=1e-9)
        assert np.allclose(hessian, gradient_fd, atol=1e-8)
        assert np.array_equal(hessian, hessian.T)


@pytest.mark.parametrize("wire_model", ["ideal", "chord"])
def test_energy_gradient_equals_newton_euler_balance(arm: ArmConfig, wire_model: str) -> None:
    model = StaticsModel(arm, wire_model)
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(10):
        theta, tensions, load = _random_case(rng)
        balance = newton_euler_residual_nm(theta, tensions, load, arm, wire_model)
        assert np.allclose(model.gradient(theta, tensions, load), balance, atol=1e-14)


def test_free_equilibrium_has_zero_newton_euler_residual(arm: ArmConfig) -> None:
    free_arm = dataclasses.replace(arm, joint_stops_enabled=False)
    solution = forward_statics(free_arm, (7.0, 2.0), TipLoad(0.1, -0.2, 0.003))
    assert not any(solution.at_stop)
    residual = newton_euler_residual_nm(solution.theta_rad, (7.0, 2.0),
                                        TipLoad(0.1, -0.2, 0.003), arm)
    assert np.max(np.abs(residual)) < 1e-10


def test_stops_satisfy_complementarity(arm: ArmConfig) -> None:
    load = TipLoad(fey_n=-1.0)
    solution = forward_statics(arm, (12.0, 2.0), load)
    limit = arm.joint_stop_rad
    gradient = StaticsModel(arm).gradient(solution.theta_rad, (12.0, 2.0), load)
    assert np.all(np.abs(solution.theta_rad) <= limit + 1e-12)
    for side, theta, grad, contact in zip(solution.stop_side, solution.theta_rad, gradient,
                                          solution.contact_torque_nm, strict=True):
        if side == 0:
            assert abs(grad) < 1e-9 and contact == 0.0
        elif side > 0:   # upper stop pushes the joint back down: dV/dtheta <= 0
            assert theta == pytest.approx(limit) and grad < 0 and contact == grad
        else:
            assert theta == pytest.approx(-limit) and grad > 0 and contact == grad


def test_exp2_gives_s_shape_with_first_joints_low_and_last_high(arm: ArmConfig) -> None:
    for t1 in (10.0, 11.0, 12.0):
        sides = forward_statics(arm, (t1, 2.0), TipLoad(fey_n=-1.0)).stop_side
        assert list(sides[:3]) == [-1, -1, -1]
        assert sides[-1] == 1
        assert all(side == 0 for side in sides[3:6])
    # More pull locks more distal joints at the upper stop.
    at_12 = forward_statics(arm, (12.0, 2.0), TipLoad(fey_n=-1.0)).stop_side
    assert int(np.sum(at_12 == 1)) >= 2


PAPER_EXP1_MM = {2.0: (-2.66, 2.62), 7.0: (10.72, -11.19), 8.0: (14.57, -15.32)}


@pytest.mark.parametrize("t1", sorted(PAPER_EXP1_MM))
def test_paper_exp1_wire_length_changes_within_half_mm(arm: ArmConfig, t1: float) -> None:
    free_arm = dataclasses.replace(arm, joint_stops_enabled=False)
    theta = forward_statics(free_arm, (t1, 2.0)).theta_rad
    ours_mm = 1e3 * paper_eq2_length_change_m(theta, arm)
    assert np.all(np.abs(ours_mm - np.array(PAPER_EXP1_MM[t1])) < 0.5)


def test_paper_exp1_case2_is_not_reproducible(arm: ArmConfig) -> None:
    free_arm = dataclasses.replace(arm, joint_stops_enabled=False)
    theta = forward_statics(free_arm, (6.0, 2.0)).theta_rad
    ours_mm = 1e3 * paper_eq2_length_change_m(theta, arm)
    assert np.all(np.abs(ours_mm - np.array([3.24, -3.35])) > 3.0)


@pytest.mark.parametrize("pretension", [0.0, 1.0, 3.0, 4.0])
def test_ideal_model_shape_is_independent_of_pretension(arm: ArmConfig, pretension: float) -> None:
    reference = forward_statics(arm, (2.0, 2.0)).theta_rad
    theta = forward_statics(arm, (pretension, pretension)).theta_rad
    assert np.allclose(theta, reference, atol=1e-12)
    assert np.max(np.abs(reference)) > 0.05  # gravity alone does bend the arm


def test_chord_model_softens_by_about_0p6_percent_per_newton(arm: ArmConfig) -> None:
    # Small pure bending (no gravity) isolates the stiffness: tip angle ~ M / k_eff.
    no_gravity = dataclasses.replace(arm, joint_stops_enabled=False, gravity_m_per_s2=0.0)
    chord = StaticsModel(no_gravity, "chord")
    ideal = StaticsModel(no_gravity, "ideal")
    for sum_t in (2.0, 8.0):
        tensions = (0.5 * sum_t + 0.05, 0.5 * sum_t - 0.05)
        bend_chord = float(np.sum(forward_statics(chord, tensions).theta_rad))
        bend_ideal = float(np.sum(forward_statics(ideal, tensions).theta_rad))
        softening = bend_chord / bend_ideal - 1.0
        # Small angles: k theta = M + (T1+T2) h0/4 theta, so theta = M / (k (1 - x)).
        x = sum_t * arm.joint_gap_m / 4.0 / arm.joint_stiffness
        assert softening == pytest.approx(x / (1.0 - x), rel=0.01)
        assert 0.0055 < x / sum_t < 0.0065


def test_warm_start_keeps_the_branch_of_a_bistable_case(arm: ArmConfig) -> None:
    # A tip weight with a strong pull: an S shape (reached from straight) and a fully curled
    # shape (reached from a curled start), both stable.
    load = TipLoad(fey_n=-0.8)
    tensions = (17.0, 2.0)
    model = StaticsModel(arm)
    s_shape = forward_statics(model, tensions, load)
    curled = solve_equilibrium(model, tensions, load, np.full(9, arm.joint_stop_rad))
    assert list(s_shape.stop_side[:1]) == [-1] and all(curled.stop_side == 1)
    assert np.max(np.abs(s_shape.theta_rad - curled.theta_rad)) > 0.3
    nudged = curled.theta_rad - 0.01
    again = forward_statics(model, tensions, load, theta_start_rad=nudged)
    assert np.allclose(again.theta_rad, curled.theta_rad, atol=1e-12)
    near_s = forward_statics(model, tensions, load, theta_start_rad=s_shape.theta_rad + 0.01)
    assert np.allclose(near_s.theta_rad, s_shape.theta_rad, atol=1e-9)


def test_solver_that_cannot_converge_raises(arm: ArmConfig) -> None:
    with pytest.raises(ConvergenceError, match="did not converge"):
        solve_equilibrium(StaticsModel(arm), (9.0, 2.0), TipLoad(fey_n=-0.5),
                          np.zeros(9), max_iterations=1)


@pytest.mark.parametrize("bad", [(math.nan, 2.0), (2.0, -0.1), (1.0, 2.0, 3.0), (math.inf, 1.0)])
def test_bad_tensions_are_rejected(arm: ArmConfig, bad: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match=r"T1|T2|tension_n"):
        forward_statics(arm, bad)


def test_bad_warm_start_shape_is_rejected(arm: ArmConfig) -> None:
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        forward_statics(arm, (2.0, 2.0), theta_start_rad=np.zeros(8))
    with pytest.raises(ValueError, match="finite"):
        TipLoad(fey_n=math.nan)


def test_wire_geometry_matches_chords_and_jacobian(arm: ArmConfig) -> None:
    theta = np.random.default_rng(3).uniform(-0.24, 0.24, 9)
    upper, lower = arm.wire_offsets_m
    expected = [np.sum(wire_chord_lengths_m(theta, e, arm.joint_gap_m) - arm.joint_gap_m)
                for e in (upper, lower)]
    change = wire_length_change_m(theta, arm)
    assert np.allclose(change, expected)
    step = 1e-7
    numeric = np.column_stack([
        (wire_length_change_m(theta + step * e, arm) - wire_length_change_m(theta - step * e, arm))
        / (2 * step) for e in np.eye(9)])
    assert np.allclose(wire_length_jacobian(theta, arm), numeric, atol=1e-9)
    # Bending up shortens the upper wire.
    up = wire_length_change_m(np.full(9, 0.1), arm)
    assert up[0] < 0 < up[1]


def test_pulley_reel_in_includes_wire_stretch(arm: ArmConfig) -> None:
    change = np.array([-0.01, 0.009])
    tension = np.array([10.0, 2.0])
    reel_in = pulley_reel_in_m(change, tension, arm)
    stretch = tension * arm.wire_free_length_m / (arm.wire_modulus_pa * math.pi / 4 * 0.0005**2)
    assert np.allclose(reel_in, -change + stretch)
    # 0.024 % strain at 10 N on the 0.5 mm steel wire, as the paper says.
    assert stretch[0] / arm.wire_free_length_m == pytest.approx(2.5e-4, rel=0.05)
    assert np.allclose(pulley_angle_rad(reel_in, arm), reel_in / arm.pulley_radius_m)


def test_constant_curvature_guess_inverts_eq8(arm: ArmConfig) -> None:
    for theta_uniform in (-0.2, 0.05, 0.2):
        x, y = constant_curvature_tip(theta_uniform, 9, arm.link_length_m)
        tip = tip_pose(np.full(9, theta_uniform), arm)
        assert (x, y) == pytest.approx((tip.x_m, tip.y_m), abs=1e-12)
        assert np.allclose(constant_curvature_guess(x, y, 9), theta_uniform)
    points = joint_positions_m(np.zeros(9), arm.link_length_m)
    assert points[-1] == pytest.approx([9 * 0.015, 0.0])


def test_cached_lever_matrix_follows_the_tip_force(arm: ArmConfig) -> None:
    """The model caches its lever matrix per tip force: switching loads back and forth must
    give exactly what a fresh model gives."""
    model = StaticsModel(arm)
    theta = np.random.default_rng(RNG_SEED).uniform(-0.2, 0.2, arm.link_count)
    loads = [TipLoad(0.3, -0.2, 0.01), TipLoad(), TipLoad(0.3, -0.2, 0.01), TipLoad(0.0, 0.5)]
    for load in loads:
        ours = model.evaluate(theta, (6.0, 2.0), load)
        fresh = StaticsModel(arm).evaluate(theta, (6.0, 2.0), load)
        assert np.array_equal(ours.gradient, fresh.gradient)
        assert ours.energy == fresh.energy
        residual = newton_euler_residual_nm(theta, (6.0, 2.0), load, arm)
        assert np.allclose(ours.gradient, residual, rtol=0, atol=1e-12)
