"""The pretension an unknown tip weight cannot make slack, from the statics model.

A weight hung at once is a step of tip force the pulleys cannot meet in zero time: for the
first cycles they stand still and the arm bends under it at fixed reel-ins. With the reel-in
s = c_w T - dl(theta) (wire stretch less the path change) held, a tip force dF moves the wire
tensions by

    C dT = J_path dtheta/dF dF,   dtheta/dF = H^-1 l,   C = c_w I - J_path dtheta/dT,

H the Hessian of the potential on the free joints, l_i = (p_tip - p_(i-1)) x f the lever of a
unit force f along gravity about pin i, C the wires' compliance the tension PI already uses
(controller.control_setup). A weight bends the arm toward gravity: the wire on that side
shortens its path and loses tension. On the quasi-static arm this is the whole step (nothing
overshoots), and the law's feedback only reduces it afterwards, so it is the bound.

The inverse statics holds the slack-side wire at the pretension Tp and pulls the other one
(controller.inverse), so at moment M the tensions are Tp + pull_i(M). The smallest pretension
for which a weight up to `max_unknown_tip_mass_kg` cannot unload a wire below `min_tension_n`
at any reachable moment is

    Tp* = min_tension_n + max over M, i of (unload_i(M) - pull_i(M)),

unload_i = -dT_i/dF m_max g (the sensitivities depend on Tp a little: a fixed-point pass or
two settles it). The model leaves out the plant's series compliance, which only softens the
step, so Tp* errs on the safe side there; the model's stiffness and spacing errors are the
family's +-8 % / +-5 % and are not covered beyond that margin of the compliance.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from controller.config import ArmConfig, ConfigError
from controller.control_config import ControlConfig
from controller.forward import forward_statics
from controller.inverse import InverseStatics
from controller.kinematics import FloatArray, joint_positions_m, wire_length_jacobian
from controller.statics import StaticsModel, TipLoad

MOMENT_SAMPLES = 41  # across -M_max..M_max: the unload varies smoothly with the pose
FIXED_POINT_PASSES = 3


@dataclass(frozen=True)
class SlackMargin:
    """The worst case of one pretension: required_pretension_n (N) is Tp*, the smallest
    pretension with every wire at or above min_tension_n; worst_unload_n (N) the largest
    tension drop of a wire at the pretension, at moment worst_moment_nm (N*m) on wire
    worst_wire (0 or 1)."""

    required_pretension_n: float
    worst_unload_n: float
    worst_moment_nm: float
    worst_wire: int


def tension_per_tip_force(model: StaticsModel, theta_rad: FloatArray,
                          tension_n: tuple[float, float], load: TipLoad, stop_side: np.ndarray,
                          direction: tuple[float, float]) -> FloatArray:
    """dT/dF at fixed pulleys, (2,) N/N, for a tip force along the unit `direction` at the
    equilibrium theta_rad (N,) with arm tensions (N) and load; joints on a stop are held."""
    free = np.flatnonzero(stop_side == 0)
    compliance = model.arm.wire_compliance_m_per_n * np.eye(2)
    if free.size == 0:
        return np.zeros(2)
    _, hessian = model.gradient_and_hessian(theta_rad, tension_n, load)
    tension_rows = np.vstack([model.tension_moment_derivative(theta_rad, 1.0, 0.0),
                              model.tension_moment_derivative(theta_rad, 0.0, 1.0)])
    points = joint_positions_m(theta_rad, model.link_length_m, model.base_angle_rad)
    arm_x = points[-1, 0] - points[:-1, 0]
    arm_y = points[-1, 1] - points[:-1, 1]
    lever = arm_x * direction[1] - arm_y * direction[0]
    rhs = np.vstack([-tension_rows[:, free], lever[free]]).T  # (free, 3)
    dtheta = np.linalg.solve(hessian[np.ix_(free, free)], rhs)
    path = wire_length_jacobian(theta_rad, model.arm)[:, free]
    bent = compliance - path @ dtheta[:, :2]
    change: FloatArray = np.asarray(np.linalg.solve(bent, path @ dtheta[:, 2]), dtype=np.float64)
    return change


def slack_margin(arm: ArmConfig, pretension_n: float, max_tension_n: float,
                 min_tension_n: float, max_tip_mass_kg: float, load: TipLoad) -> SlackMargin:
    """The worst unload of a weight up to `max_tip_mass_kg` (kg, along the arm's gravity) at
    `pretension_n` over the reachable moments, and the pretension Tp* it asks for (see the
    module docstring); `load` is the tip load the feedforward already assumes."""
    inverse = InverseStatics(arm, pretension_n=pretension_n, max_tension_n=max_tension_n)
    model = inverse.model
    weight_n = max_tip_mass_kg * arm.gravity_m_per_s2
    direction = arm.gravity_direction
    limit = inverse.moment_limit_nm
    worst = (-np.inf, 0.0, 0, 0.0)  # (unload - pull, moment, wire, unload)
    theta = None
    for moment in np.linspace(-limit, limit, MOMENT_SAMPLES):
        tensions = inverse.tensions_for_moment(float(moment))
        equilibrium = forward_statics(model, tensions, load, theta)
        theta = equilibrium.theta_rad
        change = tension_per_tip_force(model, theta, tensions, load, equilibrium.stop_side,
                                       direction) * weight_n
        for wire in (0, 1):
            unload = -float(change[wire])
            excess = unload - (tensions[wire] - pretension_n)
            if excess > worst[0]:
                worst = (excess, float(moment), wire, unload)
    excess, moment, wire, unload = worst
    return SlackMargin(min_tension_n + max(excess, 0.0), unload, moment, wire)


def required_pretension_n(arm: ArmConfig, pretension_n: float, max_tension_n: float,
                          min_tension_n: float, max_tip_mass_kg: float,
                          load: TipLoad) -> SlackMargin:
    """`slack_margin` iterated to its fixed point Tp* (never below `pretension_n`'s answer)."""
    margin = slack_margin(arm, pretension_n, max_tension_n, min_tension_n, max_tip_mass_kg, load)
    for _ in range(FIXED_POINT_PASSES - 1):
        candidate = max(pretension_n, margin.required_pretension_n)
        if candidate >= max_tension_n:
            break
        margin = slack_margin(arm, candidate, max_tension_n, min_tension_n, max_tip_mass_kg,
                              load)
    return margin


@functools.lru_cache(maxsize=16)
def law_pretension_n(arm: ArmConfig, control: ControlConfig, load: TipLoad) -> float:
    """The pretension the control law holds, N: the arm's `pretension_n` (never below
    `min_tension_n`), raised to Tp* when `pretension_from_tip_load_enabled` (cached: the
    configs are frozen, and every law built from the same ones asks the same)."""
    configured = float(max(arm.pretension_n, control.min_tension_n))
    if not control.pretension_from_tip_load_enabled or control.max_unknown_tip_mass_kg <= 0.0:
        return configured
    margin = required_pretension_n(arm, configured, control.max_tension_n,
                                   control.min_tension_n, control.max_unknown_tip_mass_kg, load)
    required = margin.required_pretension_n
    if required >= control.max_tension_n:
        raise ConfigError("control config", "max_unknown_tip_mass_kg",
                          control.max_unknown_tip_mass_kg,
                          f"needs a pretension of {required:.3g} N to keep every wire above "
                          f"min_tension_n = {control.min_tension_n:g} N, not below "
                          f"max_tension_n = {control.max_tension_n:g} N")
    return max(configured, required)
