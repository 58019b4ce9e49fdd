"""Forward statics: tensions and tip loads -> joint angles, with hard joint stops.

The equilibrium is the bound-constrained minimum of the energy V (controller.statics), found by
a projected Newton method (Bertsekas 1982) with an Armijo line search along the projection arc.
A joint whose angle sits at a stop while V pushes it further is held there; its contact torque
is what the stop exerts. Where V is not convex (bistable load cases) the Newton matrix is
shifted to be positive definite, so every step descends and the solver stays on the branch it
started from: warm-start from the previous solution to follow the physical one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dposv

from controller.config import ArmConfig
from controller.errors import ConvergenceError
from controller.kinematics import FloatArray, as_joint_angles
from controller.statics import NO_LOAD, StaticsModel, TipLoad, check_tensions

GRADIENT_TOLERANCE_NM = 1e-10
ACTIVE_MARGIN_RAD = 1e-9
ARMIJO_SLOPE = 1e-4
MAX_ITERATIONS = 100
ROUNDOFF = 1e-14


@dataclass(frozen=True)
class ForwardSolution:
    """An equilibrium of the arm.

    theta_rad (N,) joint angles; stop_side (N,) -1 at the lower stop, +1 at the upper, 0 free;
    contact_torque_nm (N,) torque the stop exerts on the joint (0 where free); iterations used;
    residual_nm the largest projected gradient left.
    """

    theta_rad: FloatArray
    stop_side: np.ndarray
    contact_torque_nm: FloatArray
    iterations: int
    residual_nm: float

    @property
    def at_stop(self) -> list[bool]:
        return [bool(side != 0) for side in self.stop_side]


def active_sides(
    theta: FloatArray, gradient: FloatArray, lower: FloatArray, upper: FloatArray
) -> np.ndarray:
    """Joints held at a stop: at (or within a hair of) a bound and pushed outward by V."""
    at_lower = (theta <= lower + ACTIVE_MARGIN_RAD) & (gradient > 0.0)
    at_upper = (theta >= upper - ACTIVE_MARGIN_RAD) & (gradient < 0.0)
    return at_upper.astype(np.int8) - at_lower.astype(np.int8)


def sides_at_bounds(theta: FloatArray, lower: FloatArray, upper: FloatArray) -> np.ndarray:
    """Stop sides of a stepped (not yet evaluated) state: the joints a step put on a bound.
    Whether each stays there is decided by the next evaluation (`active_sides`)."""
    at_upper = theta >= upper - ACTIVE_MARGIN_RAD
    at_lower = theta <= lower + ACTIVE_MARGIN_RAD
    sides: np.ndarray = at_upper.astype(np.int8) - at_lower.astype(np.int8)
    return sides


def descent_direction(hessian: FloatArray, gradient: FloatArray) -> FloatArray:
    """Newton direction -H^-1 g, with H shifted to positive definite where it is not.

    `gradient` may be (n,) or (n, k) for several right-hand sides.

    LAPACK's Cholesky is called directly: on N = 9 numpy.linalg's per-call overhead is most
    of the cost of a Newton iteration.
    """
    if gradient.shape[0] == 0:
        return np.zeros_like(gradient)
    _, solution, info = dposv(hessian, gradient)  # Cholesky factor and solve in one call
    if info == 0:
        newton: FloatArray = -solution
        return newton
    eigenvalues, eigenvectors = np.linalg.eigh(hessian)
    floor = max(1e-6 * float(np.max(np.abs(eigenvalues))), 1e-12)
    shifted = np.maximum(np.abs(eigenvalues), floor)
    if gradient.ndim == 2:
        shifted = shifted[:, None]
    modified: FloatArray = -(eigenvectors @ ((eigenvectors.T @ gradient) / shifted))
    return modified


def solve_equilibrium(
    model: StaticsModel,
    tensions: tuple[float, float],
    load: TipLoad,
    theta_start: FloatArray,
    max_iterations: int = MAX_ITERATIONS,
    tolerance_nm: float = GRADIENT_TOLERANCE_NM,
) -> ForwardSolution:
    """Projected Newton on V from `theta_start` (clipped into the stops). Raises on failure."""
    lower, upper = model.lower_rad, model.upper_rad
    theta = np.minimum(np.maximum(theta_start, lower), upper)
    evaluation = model.evaluate(theta, tensions, load)
    energy, gradient, hessian = evaluation.energy, evaluation.gradient, evaluation.hessian
    assert hessian is not None
    residual = np.inf
    for iteration in range(max_iterations + 1):
        sides = active_sides(theta, gradient, lower, upper)
        free = sides == 0
        residual = float(np.max(np.abs(gradient[free]), initial=0.0))
        if residual <= tolerance_nm:
            return ForwardSolution(theta, sides, np.where(free, 0.0, gradient),
                                   iteration, residual)
        if iteration == max_iterations:
            break
        if free.all():
            step = descent_direction(hessian, gradient)
        else:
            step = np.zeros_like(theta)
            step[free] = descent_direction(hessian[free][:, free], gradient[free])
        accepted = _armijo_step(model, tensions, load, theta, energy, gradient, step)
        if accepted is None:
            # No decrease representable in floating point: at the minimum to round-off.
            break
        theta, energy, gradient, hessian = accepted
    if residual <= 1e3 * tolerance_nm:
        return ForwardSolution(theta, sides, np.where(free, 0.0, gradient), iteration, residual)
    raise ConvergenceError("forward statics did not converge", iteration, residual)


def _armijo_step(
    model: StaticsModel,
    tensions: tuple[float, float],
    load: TipLoad,
    theta: FloatArray,
    energy: float,
    gradient: FloatArray,
    step: FloatArray,
) -> tuple[FloatArray, float, FloatArray, FloatArray] | None:
    """Backtrack along the projection arc clip(theta + t step) until V drops enough.

    Returns the accepted point with its energy, gradient and Hessian (evaluated together,
    because the full Newton step is almost always accepted), or None if no step decreases V.
    """
    lower, upper = model.lower_rad, model.upper_rad
    scale = 1.0
    for _ in range(40):
        trial = np.minimum(np.maximum(theta + scale * step, lower), upper)
        evaluation = model.evaluate(trial, tensions, load)
        decrease = float(gradient @ (trial - theta))
        # Near the minimum the predicted decrease is below the round-off of V itself; the
        # Newton step is then taken as it is (its quadratic convergence is what we want).
        negligible = -decrease <= ROUNDOFF * max(1.0, abs(energy))
        if negligible or evaluation.energy <= energy + ARMIJO_SLOPE * decrease:
            assert evaluation.hessian is not None
            return trial, evaluation.energy, evaluation.gradient, evaluation.hessian
        scale *= 0.5
    return None


def forward_statics(
    arm: ArmConfig | StaticsModel,
    tension_n: ArrayLike,
    load: TipLoad = NO_LOAD,
    theta_start_rad: ArrayLike | None = None,
) -> ForwardSolution:
    """Joint angles of the arm for wire tensions (T1 upper, T2 lower) in N and a tip load.

    `theta_start_rad` (N,) warm-starts the solver (use the previous solution to stay on the
    physical branch of a bistable case); by default the arm starts straight.
    """
    model = arm if isinstance(arm, StaticsModel) else StaticsModel(arm)
    tensions = check_tensions(np.asarray(tension_n, dtype=np.float64))
    if theta_start_rad is None:
        start = np.zeros(model.link_count)
    else:
        start = as_joint_angles(theta_start_rad, model.link_count)
    return solve_equilibrium(model, tensions, load, start)
