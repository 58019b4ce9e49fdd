"""Inverse statics: round trips through forward statics, reachability, per-cycle tracking."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.forward import forward_statics
from controller.inverse import InverseStatics, Target, TargetKind
from controller.kinematics import (
    pulley_angle_rad,
    pulley_reel_in_m,
    tip_pose,
    wire_length_change_m,
)
from controller.statics import TipLoad


def _random_reachable_target(rng: np.random.Generator, arm: ArmConfig,
                             load: TipLoad) -> tuple[Target, np.ndarray]:
    """A target made by forward statics at random tensions, so it is reachable."""
    pull = float(rng.uniform(0.0, 5.0))
    tensions = (2.0 + pull, 2.0) if rng.uniform() < 0.7 else (2.0, 2.0 + pull)
    theta = forward_statics(arm, tensions, load).theta_rad
    return _target_of(str(rng.choice(["tip_angle", "tip_x", "tip_y", "tip_xy"])), arm,
                      theta), theta


def _target_of(kind: str, arm: ArmConfig, theta: np.ndarray) -> Target:
    from controller.kinematics import tip_pose

    tip = tip_pose(theta, arm)
    return {
        "tip_angle": Target.tip_angle(tip.angle_rad),
        "tip_x": Target.tip_x(tip.x_m),
        "tip_y": Target.tip_y(tip.y_m),
        "tip_xy": Target.tip_xy(tip.x_m, tip.y_m),
    }[kind]


def test_inverse_then_forward_round_trip(arm: ArmConfig) -> None:
    rng = np.random.default_rng(7)
    inverse = InverseStatics(arm)
    for _ in range(12):
        load = TipLoad(float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.2, 0.05)), 0.0)
        target, _ = _random_reachable_target(rng, arm, load)
        solution = inverse.solve(target, load)
        assert solution.reachable and solution.converged, target
        assert min(solution.tension_n) == pytest.approx(inverse.pretension_n)
        forward = forward_statics(arm, solution.tension_n, load, solution.theta_rad)
        assert np.allclose(forward.theta_rad, solution.theta_rad, atol=1e-8)
        tolerance = 1e-4 if target.kind == "tip_xy" else 1e-6
        assert np.all(np.abs(solution.target_error) < tolerance)


def test_solution_carries_consistent_wire_motion(arm: ArmConfig) -> None:
    solution = InverseStatics(arm).solve(Target.tip_angle(math.radians(45)))
    change = wire_length_change_m(solution.theta_rad, arm)
    reel_in = pulley_reel_in_m(change, solution.tension_n, arm)
    assert np.allclose(solution.wire_length_change_m, change)
    assert np.allclose(solution.pulley_angle_rad, pulley_angle_rad(reel_in, arm))
    assert solution.tension_n[0] > solution.tension_n[1]   # bending up pulls wire 1
    assert solution.pulley_angle_rad[0] > 0 > solution.pulley_angle_rad[1]


def test_negative_target_pulls_the_lower_wire(arm: ArmConfig) -> None:
    solution = InverseStatics(arm).solve(Target.tip_angle(math.radians(-60)))
    assert solution.reachable
    assert solution.tension_n[0] == pytest.approx(arm.pretension_n)
    assert solution.tension_n[1] > arm.pretension_n
    assert solution.moment_nm < 0


def test_unreachable_target_is_flagged_with_nearest_solution(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    too_far = inverse.solve(Target.tip_angle(math.radians(170)))
    assert not too_far.reachable
    # Every joint at its upper stop is as far as the arm can bend.
    assert all(too_far.stop_side == 1)
    assert too_far.tip.angle_rad == pytest.approx(9 * arm.joint_stop_rad)
    off_curve = inverse.solve(Target.tip_xy(0.05, -0.05))
    assert not off_curve.reachable
    assert np.linalg.norm(off_curve.target_error) > 1e-3


def test_tension_limit_bounds_the_reachable_set(arm: ArmConfig) -> None:
    weak = InverseStatics(arm, max_tension_n=4.0)
    solution = weak.solve(Target.tip_angle(math.radians(90)))
    assert not solution.reachable
    assert solution.tension_n[0] == pytest.approx(4.0)


def test_per_cycle_update_tracks_a_moving_target(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    load = TipLoad(fey_n=-0.1)
    solution = inverse.solve(Target.tip_angle(0.5), load)
    errors = []
    for cycle in range(1, 1001):   # a 0.5 Hz sine sampled at 1 kHz
        angle = 0.5 + 0.3 * math.sin(2 * math.pi * 0.5 * cycle * 1e-3)
        solution = inverse.update(solution, Target.tip_angle(angle), load)
        errors.append(abs(float(solution.target_error[0])))
    assert max(errors) < 1e-6
    exact = inverse.solve(Target.tip_angle(angle), load, previous=solution)
    assert abs(exact.moment_nm - solution.moment_nm) < 1e-6
    assert np.allclose(exact.theta_rad, solution.theta_rad, atol=1e-6)


def test_update_of_converged_state_reports_converged(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    solution = inverse.solve(Target.tip_y(0.03))
    again = inverse.update(solution, Target.tip_y(0.03))
    assert again.converged and again.iterations == 1
    assert again.moment_nm == solution.moment_nm


def test_update_follows_a_stop_contact(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    solution = inverse.solve(Target.tip_angle(math.radians(100)))
    for _ in range(200):
        solution = inverse.update(solution, Target.tip_angle(math.radians(120)), max_iterations=2)
        on_stop = np.isclose(np.abs(solution.theta_rad), arm.joint_stop_rad, atol=1e-9)
        assert np.array_equal(on_stop, solution.stop_side != 0)  # sides describe theta_rad
    exact = inverse.solve(Target.tip_angle(math.radians(120)))
    assert any(exact.stop_side == 1)
    assert np.allclose(solution.theta_rad, exact.theta_rad, atol=1e-6)


@pytest.mark.parametrize(("kind", "value"), [
    ("tip_angle", (math.nan,)), ("tip_xy", (0.1,)), ("elbow", (0.1,)), ("tip_x", (math.inf,)),
])
def test_bad_targets_are_rejected(kind: str, value: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="target"):
        Target(kind, value)  # type: ignore[arg-type]  # a name, as the CLI gives it


def test_bad_pretension_is_rejected(arm: ArmConfig) -> None:
    with pytest.raises(ValueError, match="pretension"):
        InverseStatics(arm, pretension_n=30.0)


def test_update_reuses_the_solution_geometry_only_for_its_own_angles(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    load = TipLoad(fex_n=0.05, fey_n=-0.1)
    solution = inverse.solve(Target.tip_angle(0.5), load)
    assert solution.geometry is not None and solution.geometry.theta is solution.theta_rad
    with pytest.raises(ValueError):
        solution.theta_rad[0] = 0.0  # read-only: the cached trigonometry cannot go stale
    target = Target.tip_angle(0.51)
    cached = inverse.update(solution, target, load)
    # A solution carrying another pose's geometry (or none) must be recomputed, not trusted.
    other = inverse.solve(Target.tip_angle(-0.3), load).geometry
    mismatched = dataclasses.replace(solution, geometry=other)
    for previous in (mismatched, dataclasses.replace(solution, geometry=None)):
        fresh = inverse.update(previous, target, load)
        assert np.array_equal(fresh.theta_rad, cached.theta_rad)
        assert fresh.moment_nm == cached.moment_nm
    # The stepped state's reported tip and wire motion are those of its own angles.
    assert cached.tip.angle_rad == pytest.approx(tip_pose(cached.theta_rad, arm).angle_rad,
                                                 abs=1e-15)
    assert np.allclose(cached.wire_length_change_m,
                       wire_length_change_m(cached.theta_rad, arm), rtol=0, atol=1e-15)


def test_a_target_kind_given_by_name_is_the_enum() -> None:
    target = Target("tip_xy", (0.1, 0.2))  # type: ignore[arg-type]  # as the CLI names it
    assert target.kind is TargetKind.TIP_XY
    assert str(target.kind) == "tip_xy"  # the name JSON and the command line use
    assert Target.tip_angle(0.3).kind is TargetKind.TIP_ANGLE
