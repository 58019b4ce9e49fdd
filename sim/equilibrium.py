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

`CoupledArm.solve` runs the projected Newton method in scalar O(N) arithmetic
(`sim.coupled_kernel`); `CoupledArm.solve_reference` is the same method on dense numpy
matrices (one `StaticsModel.evaluate` per iterate, LAPACK Cholesky), kept as the fallback for
an indefinite Hessian and as the independent check in tests/test_sim_equilibrium.py.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from controller.config import ArmConfig
from controller.forward import (
    ARMIJO_SLOPE,
    GRADIENT_TOLERANCE_NM,
    ROUNDOFF,
    active_sides,
    descent_direction,
)
from controller.kinematics import (
    FloatArray,
    TipPose,
    tip_pose,
    wire_length_change_m,
    wire_length_jacobian,
)
from controller.statics import StaticsModel, TipLoad
from sim.coupled_kernel import (
    MAX_ITERATIONS,
    CoupledKernel,
    Pair,
    Point,
    Pose,
    WireState,
)


@dataclass(frozen=True)
class Equilibrium:
    """The plant's shape and wire state after one solve.

    theta_rad (N,); spring_tension_n (2,) what the load cells feel; arm_tension_n (2,) what
    the arm feels; stretch_m (2,) e_j (negative: slack by that much); iterations; residual_nm
    the largest projected gradient left; converged; tip the tip pose of theta_rad.
    """

    theta_rad: FloatArray
    spring_tension_n: FloatArray
    arm_tension_n: FloatArray
    stretch_m: FloatArray
    iterations: int
    residual_nm: float
    converged: bool
    tip: TipPose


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


class _History:
    """What the last kernel solve left: its result and pose, its problem (`WireState.key`
    and load) and the angles of the result before it on the same trajectory (or None)."""

    __slots__ = ("earlier_angles", "equilibrium", "key", "load", "pose")

    def __init__(self, equilibrium: Equilibrium, pose: Pose, key: tuple[float, ...],
                 load: TipLoad, earlier_angles: list[float] | None) -> None:
        self.equilibrium = equilibrium
        self.pose = pose
        self.key = key
        self.load = load
        self.earlier_angles = earlier_angles


class CoupledArm:
    """The plant's arm and wires: solve the shape for pulley reel-in, friction and tip load.

    `stiffness_n_per_m` (2,) k_j of each wire's spring (0 for a broken wire); `slack_m` (2,)
    the stretch offset (positive: slack with the pulley at 0 and the arm straight).
    """

    def __init__(self, arm: ArmConfig, stiffness_n_per_m: FloatArray, slack_m: FloatArray) -> None:
        self.arm = arm
        self.model = StaticsModel(arm, wire_model="chord")
        self.kernel = CoupledKernel(self.model)
        self.stiffness_n_per_m = np.array(stiffness_n_per_m, dtype=np.float64).reshape(2)
        self.slack_m = np.array(slack_m, dtype=np.float64).reshape(2)
        self.reference_solves = 0  # solves handed to the dense reference (H0 not PD)
        self.skipped_solves = 0  # solves whose problem was the previous one (its answer holds)
        self._last: _History | None = None

    def solve(self, reel_in_m: Pair, ratio: Pair, load: TipLoad,
              theta_start: FloatArray, tolerance_nm: float = GRADIENT_TOLERANCE_NM,
              ) -> Equilibrium:
        """Projected Newton on U from `theta_start` (the previous state: quasi-static), in
        scalar O(N) arithmetic (`sim.coupled_kernel`); the dense `solve_reference` where the
        kernel declines.

        A start that is the last result's own `theta_rad` continues a trajectory: the same
        problem again (pulleys, ratios, stiffness, load) returns that result, as re-solving
        would (its residual is already within the tolerance); a new one starts from the
        shape extrapolated from the last two results (the first Newton step then lands
        within the tolerance where a start at the last shape needs two). Either start
        converges to the same equilibrium to the tolerance. Never raises on
        non-convergence: a plant has to keep going, so the best iterate is returned with
        `converged=False` and the caller counts it.
        """
        wires = WireState(reel_in_m, ratio, self.stiffness_n_per_m.tolist(),
                          self.slack_m.tolist())
        key = wires.key()
        last = self._last
        continuing = last is not None and theta_start is last.equilibrium.theta_rad
        if last is not None and continuing:
            if (key == last.key and (load is last.load or load == last.load)
                    and last.equilibrium.residual_nm <= tolerance_nm):
                return self._unchanged(last)
            start = self._continued_start(last)
        else:
            lower, upper = self.kernel.lower_rad, self.kernel.upper_rad
            start = self.kernel.pose([min(max(angle, lower), upper)
                                      for angle in theta_start.tolist()])
        result = self.kernel.solve(start, wires, load, tolerance_nm)
        if result is None:
            self.reference_solves += 1
            self._last = None
            return self.solve_reference(reel_in_m, ratio, load, theta_start, tolerance_nm)
        point = result.point
        equilibrium = _equilibrium(point, wires, result.iterations, result.residual_nm,
                                   tolerance_nm, self.kernel)
        earlier = last.pose.angles if last is not None and continuing else None
        self._last = _History(equilibrium, point.pose, key, load, earlier)
        return equilibrium

    def _unchanged(self, last: _History) -> Equilibrium:
        """The last result again, reporting the 0 iterations a re-solve would take."""
        self.skipped_solves += 1
        if last.equilibrium.iterations:
            last.equilibrium = dataclasses.replace(last.equilibrium, iterations=0)
        last.earlier_angles = None  # standing still: nothing to extrapolate
        return last.equilibrium

    def _continued_start(self, last: _History) -> Pose:
        if last.earlier_angles is None:
            return last.pose
        lower, upper = self.kernel.lower_rad, self.kernel.upper_rad
        angles = [angle + angle - earlier
                  for angle, earlier in zip(last.pose.angles, last.earlier_angles, strict=True)]
        if not lower <= min(angles) or not max(angles) <= upper:
            angles = [lower if angle < lower else upper if angle > upper else angle
                      for angle in angles]
        return self.kernel.pose(angles)

    def solve_reference(self, reel_in_m: Pair, ratio: Pair,
                        load: TipLoad, theta_start: FloatArray,
                        tolerance_nm: float = GRADIENT_TOLERANCE_NM) -> Equilibrium:
        """The dense projected Newton (numpy, LAPACK Cholesky, eigenvalue shift where the
        Hessian is not positive definite): the kernel's fallback and its independent check."""
        reel_in = np.asarray(reel_in_m, dtype=np.float64)
        ratio_array = np.asarray(ratio, dtype=np.float64)
        lower, upper = self.model.lower_rad, self.model.upper_rad
        theta = np.minimum(np.maximum(theta_start, lower), upper)
        point = _Iterate(self, theta, reel_in, ratio_array, load)
        residual = np.inf
        for iteration in range(MAX_ITERATIONS + 1):
            sides = active_sides(point.theta, point.gradient, lower, upper)
            free = sides == 0
            residual = float(np.max(np.abs(point.gradient[free]), initial=0.0))
            if residual <= tolerance_nm or iteration == MAX_ITERATIONS:
                break
            if free.all():
                step = descent_direction(point.hessian, point.gradient)
            else:
                step = np.zeros_like(theta)
                step[free] = descent_direction(point.hessian[free][:, free],
                                                point.gradient[free])
            accepted = self._armijo(point, step, reel_in, ratio_array, load)
            if accepted is None:
                break  # no decrease representable: at the minimum to round-off
            point = accepted
        converged = residual <= 1e3 * tolerance_nm
        return Equilibrium(point.theta, point.spring_n, ratio_array * point.spring_n,
                           point.stretch_m, iteration, residual, converged,
                           tip_pose(point.theta, self.arm))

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


def _equilibrium(point: Point, wires: WireState, iterations: int, residual_nm: float,
                 tolerance_nm: float, kernel: CoupledKernel) -> Equilibrium:
    """The kernel's last point as an `Equilibrium`, its arrays read-only views of one
    block (results are shared, never changed)."""
    spring1, spring2 = point.spring_n
    ratio1, ratio2 = wires.ratio
    angles = point.pose.angles
    tip = sum(point.pose.link)
    block = np.array((spring1, spring2, ratio1 * spring1, ratio2 * spring2, *point.stretch_m,
                      *angles))
    block.flags.writeable = False
    return Equilibrium(block[6:], block[0:2], block[2:4], block[4:6], iterations, residual_nm,
                       residual_nm <= 1e3 * tolerance_nm,
                       TipPose(tip.real, tip.imag, kernel.model.base_angle_rad + sum(angles)))


def wire_stiffness_n_per_m(arm: ArmConfig, series_compliance_m_per_n: float) -> float:
    """k = 1 / (l / (E A) + c_series): free wire plus load cell and routing, N/m."""
    return 1.0 / (arm.wire_compliance_m_per_n + series_compliance_m_per_n)
