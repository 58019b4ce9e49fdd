"""What the control law derives from the model once, at start-up: the wires' tension
compliance (for the feedback gains), the reachable range of tip angles (for the target) and the
arm's shape at the pulley zero (for the feedforward and the tip estimate)."""

from __future__ import annotations

import numpy as np

from controller.config import ConfigError
from controller.control_config import ControlConfig
from controller.forward import forward_statics
from controller.inverse import InverseStatics, Target
from controller.kinematics import FloatArray, wire_length_jacobian
from controller.statics import StaticsModel, TipLoad


def tension_compliance_m_per_n(model: StaticsModel, theta_rad: FloatArray, pretension_n: float,
                               load: TipLoad) -> FloatArray:
    """C = c_w I + J_path H^-1 J_model^T at an equilibrium with both wires at the pretension,
    (2, 2) m/N: how far each pulley must reel in per newton of each wire's tension."""
    _, hessian = model.gradient_and_hessian(theta_rad, (pretension_n, pretension_n), load)
    path = wire_length_jacobian(theta_rad, model.arm)
    model_path = np.vstack([model.tension_moment_derivative(theta_rad, 1.0, 0.0),
                            model.tension_moment_derivative(theta_rad, 0.0, 1.0)])
    bending = path @ np.linalg.solve(hessian, model_path.T)
    compliance: FloatArray = model.arm.wire_compliance_m_per_n * np.eye(2) + bending
    return compliance


def reachable_tip_range_rad(inverse: InverseStatics, load: TipLoad,
                            control: ControlConfig) -> tuple[float, float]:
    """Tip angles at the largest moment either way, clamped by the configured range, rad."""
    limit = inverse.moment_limit_nm
    angles = []
    for moment in (-limit, limit):
        tensions = inverse.tensions_for_moment(moment)
        theta = forward_statics(inverse.model, tensions, load).theta_rad
        angles.append(inverse.arm.base_angle_rad + float(np.sum(theta)))
    return max(min(angles), control.target_min_rad), min(max(angles), control.target_max_rad)


def zero_pose_theta_rad(inverse: InverseStatics, load: TipLoad, control: ControlConfig,
                        equilibrium_rad: FloatArray) -> FloatArray:
    """The shape the pulley zero stands for, (N,) rad: the model's equilibrium at the
    pretension (`equilibrium_rad`), or, when the rig's tip angle at that moment was measured
    (`zero_pose_tip_angle_rad`), the model's shape with that tip angle. The real arm at the zero
    is held by friction where no model equilibrium at the pretension is, so only a measurement
    can tell where its wires are; the nearest model shape stands in for it."""
    measured_rad = control.zero_pose_tip_angle_rad
    if measured_rad is None:
        return equilibrium_rad
    solution = inverse.solve(Target.tip_angle(measured_rad), load)
    if not solution.reachable:
        raise ConfigError("control config", "zero_pose_tip_angle_rad", measured_rad,
                          "must be a tip angle the model reaches with its tension limits and "
                          f"known tip load (nearest: {solution.tip.angle_rad:.4g} rad)")
    return solution.theta_rad
