"""The per-cycle scalar step (controller.tracking_step) against a dense Newton step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.inverse import InverseSolution, InverseStatics, Target
from controller.kinematics import tip_pose, wire_length_change_m
from controller.statics import StaticsModel, TipLoad
from controller.tracking_step import TrackingKernel

RNG_SEED = 20261212


def _dense_step(inverse: InverseStatics, theta: np.ndarray, moment: float, target_rad: float,
                load: TipLoad) -> tuple[np.ndarray, float]:
    """The bordered Newton step written out with dense linear algebra on the public model."""
    model = inverse.model
    tensions = inverse.tensions_for_moment(moment)
    evaluation = model.evaluate(theta, tensions, load)
    assert evaluation.hessian is not None
    sensitivity = model.tension_moment_derivative(theta,
                                                  *inverse.tension_rates_for_moment(moment))
    u = np.linalg.solve(evaluation.hessian, evaluation.gradient)
    v = np.linalg.solve(evaluation.hessian, sensitivity)
    error = evaluation.tip_angle_rad - target_rad
    limit = inverse.moment_limit_nm  # the step's trust region and the moment's range
    delta_moment = max(-limit, min(limit, (error - u.sum()) / v.sum()))
    delta_moment = max(-limit, min(limit, moment + delta_moment)) - moment
    return theta - u - v * delta_moment, moment + delta_moment


def _arm_for(arm: ArmConfig, wire_model: str) -> ArmConfig:
    if wire_model == "ideal":
        return arm
    # The chord model holds only for small gaps: its stop limit is below the paper's 14.25 deg.
    return dataclasses.replace(arm, wire_model="chord", joint_stop_deg=10.0)


@pytest.mark.parametrize("wire_model", ["ideal", "chord"])
def test_scalar_step_equals_the_dense_newton_step(arm: ArmConfig, wire_model: str) -> None:
    rng = np.random.default_rng(RNG_SEED)
    inverse = InverseStatics(_arm_for(arm, wire_model))
    compared = 0
    for _ in range(12):
        load = TipLoad(float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.1)),
                       float(rng.uniform(-0.005, 0.005)))
        reach_rad = 1.5 * inverse.arm.joint_stop_rad
        start = inverse.solve(Target.tip_angle(float(rng.uniform(-reach_rad, reach_rad))), load)
        if np.abs(start.theta_rad).max() > inverse.model.upper_rad[0] - 0.03:
            continue  # near a stop: the general path's case, tested elsewhere
        target_rad = start.tip.angle_rad + float(rng.uniform(-2e-3, 2e-3))
        stepped = inverse.update(start, Target.tip_angle(target_rad), load)
        theta, moment = _dense_step(inverse, start.theta_rad, start.moment_nm, target_rad,
                                    load)
        assert np.allclose(stepped.theta_rad, theta, rtol=0.0, atol=1e-12)
        assert stepped.moment_nm == pytest.approx(moment, abs=1e-12)
        # What is reported is the stepped pose's own geometry.
        tip = tip_pose(stepped.theta_rad, inverse.arm)
        assert (stepped.tip.x_m, stepped.tip.y_m, stepped.tip.angle_rad) == pytest.approx(
            (tip.x_m, tip.y_m, tip.angle_rad), abs=1e-14)
        assert np.allclose(stepped.wire_length_change_m,
                           wire_length_change_m(stepped.theta_rad, inverse.arm), atol=1e-15)
        assert float(stepped.target_error[0]) == pytest.approx(tip.angle_rad - target_rad,
                                                               abs=1e-14)
        compared += 1
    assert compared >= 8


def test_scalar_step_declines_a_hessian_that_is_not_positive_definite(arm: ArmConfig) -> None:
    model = StaticsModel(arm)
    kernel = TrackingKernel(model)
    straight = np.zeros(arm.link_count)
    straight.flags.writeable = False
    buckling = TipLoad(fex_n=-5.0)  # pushes the straight arm along its axis
    hessian = model.evaluate(straight, (2.0, 2.0), buckling).hessian
    assert hessian is not None and np.linalg.eigvalsh(hessian).min() < 0.0
    rates = (1.0 / model.half_spacing_m, 0.0)
    step = kernel.step(kernel.pose(straight), 0.0, (2.0, 2.0), rates, 0.1, buckling, 1.0, 1.0,
                       1e-12)
    assert step is None
    steady = kernel.step(kernel.pose(straight), 0.0, (2.0, 2.0), rates, 0.1, TipLoad(), 1.0,
                         1.0, 1e-12)
    assert steady is not None and abs(steady.moment_nm) > 0.0



def test_a_large_jump_is_clamped_as_the_general_step_clamps_it(arm: ArmConfig) -> None:
    """From near one end of the moment range toward a target far past the other end, the
    step in M is limited to the range's width before M itself is clamped."""
    free_arm = dataclasses.replace(arm, joint_stops_enabled=False)  # no stop to hand over to
    inverse = InverseStatics(free_arm)
    start = inverse.solve(Target.tip_angle(-0.9 * abs(inverse.solve(
        Target.tip_angle(-50.0)).tip.angle_rad)))
    stepped = inverse.update(start, Target.tip_angle(50.0))
    theta, moment = _dense_step(inverse, start.theta_rad, start.moment_nm, 50.0, TipLoad())
    assert stepped.moment_nm == pytest.approx(moment, abs=1e-12)
    assert np.allclose(stepped.theta_rad, theta, rtol=0.0, atol=1e-12)


def test_a_theta_the_caller_can_change_is_not_trusted_to_the_cache(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    target = Target.tip_angle(0.3)
    solution = inverse.solve(target)
    writable = solution.theta_rad.copy()
    # Already converged: the update hands back the caller's own array, with a pose cached.
    converged = inverse.update(dataclasses.replace(solution, theta_rad=writable,
                                                   geometry=None), target)
    assert converged.converged and converged.theta_rad is writable
    writable[:] = 0.0  # the caller changes it in place: the cached pose is now wrong
    stepped = inverse.update(converged, target)
    fresh = inverse.update(dataclasses.replace(converged, theta_rad=np.zeros(arm.link_count),
                                               geometry=None), target)
    assert np.array_equal(stepped.theta_rad, fresh.theta_rad)


@pytest.mark.parametrize("far_target", [Target.tip_angle(5.0), Target.tip_y(0.5)])
def test_a_step_clipped_at_a_stop_marks_the_clipped_joints(arm: ArmConfig,
                                                           far_target: Target) -> None:
    """tip_angle takes the scalar step, tip_y the general one: from a pose clear of the stops,
    a step that lands joints on them reports them in stop_side."""
    inverse = InverseStatics(arm)
    start = inverse.solve(Target.tip_angle(0.2))
    assert not start.stop_side.any()
    stepped = inverse.update(start, far_target)
    stop = inverse.model.upper_rad
    on_stop = np.isclose(np.abs(stepped.theta_rad), stop, rtol=0.0, atol=1e-12)
    assert on_stop.any()
    assert np.array_equal(stepped.stop_side != 0, on_stop)
    assert np.array_equal(np.sign(stepped.stop_side[on_stop]),
                          np.sign(stepped.theta_rad[on_stop]))


def test_the_per_cycle_solution_is_the_frozen_dataclass_its_fields_make(arm: ArmConfig) -> None:
    inverse = InverseStatics(arm)
    start = inverse.solve(Target.tip_angle(0.3))
    stepped = inverse.update(start, Target.tip_angle(0.3005))  # built by solution_of
    fields = {field.name: getattr(stepped, field.name)
              for field in dataclasses.fields(InverseSolution)}
    rebuilt = InverseSolution(**fields)
    for name, value in fields.items():
        assert getattr(rebuilt, name) is value
    assert type(stepped) is InverseSolution and vars(stepped) == vars(rebuilt)
    with pytest.raises(dataclasses.FrozenInstanceError):
        stepped.moment_nm = 0.0  # type: ignore[misc]
    moved = dataclasses.replace(stepped, moment_nm=0.25)
    assert moved.moment_nm == 0.25 and moved.theta_rad is stepped.theta_rad
    assert "moment_nm=" in repr(stepped)
