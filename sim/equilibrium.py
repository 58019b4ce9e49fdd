"""Coupled wire-shape equilibrium of the plant: pulleys reeled in, elastic wires, joint stops.

Pulley j has reeled in s_j (m). The stretch of wire j is e_j = s_j + dP_j(theta) - slack_j,
with dP_j the exact in-arm chord path change (`kinematics.wire_length_change_m`, 0 straight).
The spring (free wire, load cell, routing) carries T_spring_j = k_j max(0, e_j); the arm feels
T_arm_j = r_j T_spring_j, with r_j the routing friction ratio (1 without friction).
The shape minimises, with the joint stops as bounds,

    U(theta) = V_arm(theta; T = 0) + sum_j 1/2 r_j k_j max(0, e_j)^2

so dU/dtheta is exactly the chord statics gradient at T = T_arm(theta), and the Hessian adds
r_j k_j J_j J_j^T for every taut wire (J_j = d dP_j / d theta). With the `chord` model
StaticsModel's wire energy is T_j dP_j, so V_arm(T = 0) = V(T) - sum_j T_j dP_j: one
evaluation per iterate gives U, its gradient and its Hessian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.config import ArmConfig
from controller.forward import (
    ARMIJO_SLOPE,
    GRADIENT_TOLERANCE_NM,
    ROUNDOFF,
    _active_sides,
    _descent_direction,
)
from controller.kinematics import FloatArray, wire_length_change_m, wire_length_jacobian
from controller.statics import StaticsModel, TipLoad

MAX_ITERATIONS = 50


@dataclass(frozen=True)
class Equilibrium:
    """The plant's shape and wire state after one solve.

    theta_rad (N,); spring_tension_n (2,) what the load cells feel; arm_tension_n (2,) what
    the arm feels; stretch_m (2,) e_j (negative: slack by that much); iterations; residual_nm
    the largest projected gradient left; converged.
    """

    theta_rad: FloatArray
    spring_tension_n: FloatArray
    arm_tension_n: FloatArray
    stretch_m: FloatArray
    iterations: int
    residual_nm: float
    converged: bool


class _Iterate:
    """U, dU/dtheta and d2U/dtheta2 at one theta (fixed pulleys, ratios and load)."""

    __slots__ = ("energy", "gradient", "hessian", "spring_n", "stretch_m", "theta")

    def __init__(self, problem: CoupledArm, theta: FloatArray, reel_in_m: FloatArray,
                 ratio: FloatArray, load: TipLoad) -> None:
        arm = problem.arm
        length_change = wire_length_change_m(theta, arm)
        stretch = reel_in_m + length_change - problem.slack_m
        spring = problem.stiffness_n_per_m * np.maximum(stretch, 0.0)
        arm_tension = ratio * spring
        evaluation = problem.model.evaluate(theta, (float(arm_tension[0]),
                                                    float(arm_tension[1])), load)
        assert evaluation.hessian is not None
        hessian = evaluation.hessian
        taut = stretch > 0.0
        if taut.any():
            jacobian = wire_length_jacobian(theta, arm)[taut]
            weights = (ratio * problem.stiffness_n_per_m)[taut]
            hessian = hessian + (jacobian.T * weights) @ jacobian
        self.theta = theta
        self.stretch_m = stretch
        self.spring_n = spring
        self.gradient = evaluation.gradient
        self.hessian = hessian
        # V(T) holds T_j dP_j; swap it for the spring's own energy (see module docstring).
        self.energy = (evaluation.energy - float(arm_tension @ length_change)
                       + 0.5 * float(arm_tension @ np.maximum(stretch, 0.0)))


class CoupledArm:
    """The plant's arm and wires: solve the shape for pulley reel-in, friction and tip load.

    `stiffness_n_per_m` (2,) k_j of each wire's spring (0 for a broken wire); `slack_m` (2,)
    the stretch offset (positive: slack with the pulley at 0 and the arm straight).
    """

    def __init__(self, arm: ArmConfig, stiffness_n_per_m: FloatArray, slack_m: FloatArray) -> None:
        self.arm = arm
        self.model = StaticsModel(arm, wire_model="chord")
        self.stiffness_n_per_m = np.array(stiffness_n_per_m, dtype=np.float64).reshape(2)
        self.slack_m = np.array(slack_m, dtype=np.float64).reshape(2)

    def solve(self, reel_in_m: FloatArray, ratio: FloatArray, load: TipLoad,
              theta_start: FloatArray, tolerance_nm: float = GRADIENT_TOLERANCE_NM,
              ) -> Equilibrium:
        """Projected Newton on U from `theta_start` (the previous state: quasi-static).

        Never raises on non-convergence: a plant has to keep going, so the best iterate is
        returned with `converged=False` and the caller counts it.
        """
        lower, upper = self.model.lower_rad, self.model.upper_rad
        theta = np.minimum(np.maximum(theta_start, lower), upper)
        point = _Iterate(self, theta, reel_in_m, ratio, load)
        residual = np.inf
        for iteration in range(MAX_ITERATIONS + 1):
            sides = _active_sides(point.theta, point.gradient, lower, upper)
            free = sides == 0
            residual = float(np.max(np.abs(point.gradient[free]), initial=0.0))
            if residual <= tolerance_nm or iteration == MAX_ITERATIONS:
                break
            if free.all():
                step = _descent_direction(point.hessian, point.gradient)
            else:
                step = np.zeros_like(theta)
                step[free] = _descent_direction(point.hessian[free][:, free],
                                                point.gradient[free])
            accepted = self._armijo(point, step, reel_in_m, ratio, load)
            if accepted is None:
                break  # no decrease representable: at the minimum to round-off
            point = accepted
        converged = residual <= 1e3 * tolerance_nm
        return Equilibrium(point.theta, point.spring_n, ratio * point.spring_n,
                           point.stretch_m, iteration, residual, converged)

    def _armijo(self, point: _Iterate, step: FloatArray, reel_in_m: FloatArray,
                ratio: FloatArray, load: TipLoad) -> _Iterate | None:
        """Backtrack along the projection arc until U drops enough (as controller.forward)."""
        lower, upper = self.model.lower_rad, self.model.upper_rad
        scale = 1.0
        for _ in range(40):
            trial = np.minimum(np.maximum(point.theta + scale * step, lower), upper)
            candidate = _Iterate(self, trial, reel_in_m, ratio, load)
            decrease = float(point.gradient @ (trial - point.theta))
            negligible = -decrease <= ROUNDOFF * max(1.0, abs(point.energy))
            if negligible or candidate.energy <= point.energy + ARMIJO_SLOPE * decrease:
                return candidate
            scale *= 0.5
        return None


def wire_stiffness_n_per_m(arm: ArmConfig, series_compliance_m_per_n: float) -> float:
    """k = 1 / (l / (E A) + c_series): free wire plus load cell and routing, N/m."""
    return 1.0 / (arm.wire_compliance_m_per_n + series_compliance_m_per_n)
