"""The statics fit of `wirearm calibrate`: arm parameters from load cells and pulley encoders.

Measurement model of one fit point (cell tensions T_j, directions sigma_j, reel-in s_j):

    arm tension   A_j = (T_j - o_j) exp(-e sigma_j)          (capstan routing, e = mu phi)
    shape         theta = equilibrium of the chord statics at (A_1, A_2), no tip load
    reel-in       s_j = c (T_j - o_j) - dP_j(theta) + b_j

with k, d, m (joint stiffness, wire spacing, vertebra mass) inside the statics, c the total
wire compliance (free wire + series), b_j each wire's unknown reel-in at the encoders' zero and
o_1 = -o_2 = delta_o / 2 the load cells' offset difference. Fitted by weighted Levenberg-
Marquardt; each residual is divided by its own noise, sigma^2 = sigma_s^2 + sum_k (C_jk
sigma_T)^2, because tension noise reaches the reel-in through the local compliance C (100x
larger where the arm bends freely than at the joint stops). The covariance is (J^T J)^-1 times
the reduced chi-square; identifiability is read off the scaled Jacobian's singular values and
the parameter correlations (docs/calibration.md).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.calibration.points import FitPoints
from controller.config import ArmConfig
from controller.errors import ConvergenceError
from controller.forward import forward_statics
from controller.kinematics import FloatArray, wire_length_change_m
from controller.statics import NO_LOAD, StaticsModel

# name, unit, log-scaled, finite-difference step (in the fitted coordinate)
PARAMETERS: tuple[tuple[str, str, bool, float], ...] = (
    ("joint_stiffness_nm_per_rad", "N*m/rad", True, 1e-4),
    ("wire_spacing_m", "m", True, 1e-4),
    ("vertebra_mass_kg", "kg", True, 1e-3),
    ("wire_compliance_m_per_n", "m/N", True, 0.0),      # analytic column
    ("routing_friction_exponent", "1", False, 1e-4),
    ("reel_in_offset1_m", "m", False, 0.0),            # analytic column
    ("reel_in_offset2_m", "m", False, 0.0),            # analytic column
    ("loadcell_offset_difference_n", "N", False, 1e-3),
)
NAMES = tuple(p[0] for p in PARAMETERS)
READING_FLOOR_M = 1.0e-6  # encoder quantum / sqrt(12), timing and model error per point
MAX_ITERATIONS = 30


@dataclass(frozen=True)
class FittedValue:
    name: str
    value: float
    unit: str
    std: float

    def as_dict(self) -> dict[str, float | str]:
        return {"value": self.value, "unit": self.unit, "std": self.std}


@dataclass(frozen=True)
class StaticsFit:
    """The fit's answer. residual_rms_m: RMS of the reel-in residuals after (m), and
    residual_rms_before_m with the input arm and the best offsets; correlation (P, P);
    singular_values of the column-scaled weighted Jacobian (largest first); predicted_m
    per experiment (M, 2) at the solution, for plots."""

    values: dict[str, FittedValue]
    residual_rms_m: float
    residual_rms_before_m: float
    chi2_reduced: float
    residual_lag1_correlation: float
    converged: bool
    iterations: int
    correlation: FloatArray
    singular_values: FloatArray
    predicted_m: dict[str, FloatArray]
    before_m: dict[str, FloatArray]

    def value(self, name: str) -> float:
        return self.values[name].value


class _Predictor:
    """Reel-in predictions for all points, warm-starting each point's shape from its last."""

    def __init__(self, arm: ArmConfig, points: Sequence[FitPoints]) -> None:
        self.arm = dataclasses.replace(arm, wire_model="chord", joint_stiffness_nm_per_rad=
                                       arm.joint_stiffness)
        self.tension_n = np.vstack([p.tension_n for p in points])
        self.direction = np.vstack([p.direction for p in points])
        self.measured_m = np.vstack([p.reel_in_m for p in points])
        self.theta_cache = np.zeros((self.tension_n.shape[0], arm.link_count))
        # Per point, the channels fitted: (1, 0; 0, 1) both wires, or (1/2, 1/2; 0, 0) their
        # mean only (common_only experiments).
        both, common = np.eye(2), np.array([[0.5, 0.5], [0.0, 0.0]])
        self.channels = np.concatenate([np.repeat((common if p.common_only else both)[None],
                                                  p.count, axis=0) for p in points])
        self.used = np.concatenate([np.tile([True, not p.common_only], (p.count, 1))
                                    for p in points])

    def project(self, values: FloatArray) -> FloatArray:
        """The fitted channels of per-wire values (M, 2) -> (M, 2)."""
        projected: FloatArray = np.einsum("mij,mj->mi", self.channels, values)
        return projected

    def arm_for(self, x: FloatArray) -> ArmConfig:
        return dataclasses.replace(self.arm, joint_stiffness_nm_per_rad=math.exp(x[0]),
                                   wire_spacing_m=math.exp(x[1]), vertebra_mass_kg=math.exp(x[2]))

    def path_change(self, x: FloatArray, tension_shift_n: FloatArray | None = None,
                    keep: bool = False) -> FloatArray:
        """dP (M, 2) of the equilibria at parameters x (cell tensions optionally shifted)."""
        arm = self.arm_for(x)
        model = StaticsModel(arm, wire_model="chord")
        offset = np.array([0.5 * x[7], -0.5 * x[7]])
        tension = self.tension_n - offset
        if tension_shift_n is not None:
            tension = tension + tension_shift_n
        arm_tension = np.maximum(tension * np.exp(-x[4] * self.direction), 0.0)
        change: FloatArray = np.empty_like(tension)
        for index, (t1, t2) in enumerate(arm_tension.tolist()):
            solution = forward_statics(model, (t1, t2), NO_LOAD, self.theta_cache[index])
            if keep:
                self.theta_cache[index] = solution.theta_rad
            change[index] = wire_length_change_m(solution.theta_rad, arm)
        return change

    def predict(self, x: FloatArray, change: FloatArray) -> FloatArray:
        offset = np.array([0.5 * x[7], -0.5 * x[7]])
        predicted: FloatArray = (math.exp(x[3]) * (self.tension_n - offset) - change
                                 + np.array([x[5], x[6]]))
        return predicted


def fit_statics(arm: ArmConfig, points: Sequence[FitPoints], *, friction_start: float = 0.05,
                compliance_start_m_per_n: float | None = None) -> StaticsFit:
    """Fit k, d, m, c, e, b_1, b_2 and delta_o to the experiments' points (see module doc).

    Raises ConvergenceError when an equilibrium cannot be solved at the start values.
    """
    predictor = _Predictor(arm, points)
    compliance = compliance_start_m_per_n or arm.wire_compliance_m_per_n
    x = np.array([math.log(arm.joint_stiffness), math.log(arm.wire_spacing_m),
                  math.log(max(arm.vertebra_mass_kg, 1e-6)), math.log(compliance),
                  friction_start, 0.0, 0.0, 0.0])
    change = predictor.path_change(x, keep=True)
    both = predictor.used[:, 1]
    start_residual = predictor.measured_m - predictor.predict(x, change)
    x[5:7] = np.mean(start_residual[both] if both.any() else start_residual, axis=0)
    before = predictor.predict(x, change)
    sigma = _noise(predictor, points, x)
    x, converged, iterations, change = _levenberg_marquardt(predictor, x, sigma, change)
    sigma = _noise(predictor, points, x)  # reweight at the solution, then polish
    x, converged_again, more, change = _levenberg_marquardt(predictor, x, sigma, change)
    residual, jacobian = _residual_and_jacobian(predictor, x, sigma, change)
    dof = max(int(predictor.used.sum()) - x.size, 1)
    chi2 = float(residual @ residual) / dof
    information = jacobian.T @ jacobian
    # Residuals of neighbouring points are correlated (pre-sliding tails, timing skew, the
    # model's own small errors drift slowly), so there are fewer independent points than
    # points: the AR(1) variance inflation (1 + r) / (1 - r) of the lag-1 correlation r.
    correlation_lag1 = _lag1_correlation(residual.reshape(-1, 2), predictor.used, points)
    inflation = min(100.0, max(1.0, (1.0 + correlation_lag1) / (1.0 - correlation_lag1)))
    covariance = np.linalg.pinv(information) * max(chi2, 1.0) * inflation
    std_fitted = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    scale = np.where(std_fitted > 0.0, std_fitted, 1.0)
    correlation = covariance / np.outer(scale, scale)
    column_scale = np.linalg.norm(jacobian, axis=0)
    column_scale[column_scale == 0.0] = 1.0
    singular = np.linalg.svd(jacobian / column_scale, compute_uv=False)
    predicted = predictor.predict(x, change)
    return StaticsFit(
        values=_values(x, std_fitted),
        residual_rms_m=_rms(predictor.project(predictor.measured_m - predicted)[predictor.used]),
        residual_rms_before_m=_rms(
            predictor.project(predictor.measured_m - before)[predictor.used]),
        chi2_reduced=chi2, residual_lag1_correlation=correlation_lag1,
        converged=converged and converged_again, iterations=iterations + more,
        correlation=correlation, singular_values=singular,
        predicted_m=_split(predicted, points), before_m=_split(before, points))


def _values(x: FloatArray, std: FloatArray) -> dict[str, FittedValue]:
    values = {}
    for index, (name, unit, logged, _) in enumerate(PARAMETERS):
        value = math.exp(x[index]) if logged else float(x[index])
        spread = value * float(std[index]) if logged else float(std[index])
        values[name] = FittedValue(name, value, unit, spread)
    return values


def _noise(predictor: _Predictor, points: Sequence[FitPoints], x: FloatArray) -> FloatArray:
    """Standard deviation (M, 2) of each residual: reading noise plus tension noise through
    the local compliance (finite differences of the prediction in each tension)."""
    base = predictor.path_change(x)
    tension_std = np.concatenate([np.full(p.count, max(p.tension_std_n, 1e-4)) for p in points])
    reading_std = np.concatenate([np.full(p.count, max(p.reel_in_std_m, READING_FLOOR_M))
                                  for p in points])
    variance = reading_std[:, None] ** 2 + np.zeros((base.shape[0], 2))
    compliance = math.exp(x[3])
    step_n = 0.01
    for wire in (0, 1):
        shift = np.zeros_like(predictor.tension_n)
        shift[:, wire] = step_n
        sensitivity = -(predictor.path_change(x, shift) - base) / step_n
        sensitivity[:, wire] += compliance
        variance += (predictor.project(sensitivity) * tension_std[:, None]) ** 2
    sigma: FloatArray = np.where(predictor.used, np.sqrt(variance), 1.0)
    return sigma


def _residual_and_jacobian(predictor: _Predictor, x: FloatArray, sigma: FloatArray,
                           change: FloatArray) -> tuple[FloatArray, FloatArray]:
    residual = (predictor.project(predictor.measured_m - predictor.predict(x, change))
                / sigma).ravel()
    columns = []
    for index, (_, _, _, step) in enumerate(PARAMETERS):
        if index == 3:
            derivative = math.exp(x[3]) * (predictor.tension_n - 0.5 * x[7] * np.array([1, -1]))
        elif index in (5, 6):
            derivative = np.zeros_like(change)
            derivative[:, index - 5] = 1.0
        else:
            shifted = x.copy()
            shifted[index] += step
            predicted = predictor.predict(shifted, predictor.path_change(shifted))
            derivative = (predicted - predictor.predict(x, change)) / step
        columns.append((-predictor.project(derivative) / sigma).ravel())
    return residual, np.column_stack(columns)


def _levenberg_marquardt(predictor: _Predictor, x: FloatArray, sigma: FloatArray,
                         change: FloatArray) -> tuple[FloatArray, bool, int, FloatArray]:
    damping = 1e-3
    residual, jacobian = _residual_and_jacobian(predictor, x, sigma, change)
    cost = float(residual @ residual)
    for iteration in range(1, MAX_ITERATIONS + 1):
        information = jacobian.T @ jacobian
        gradient = jacobian.T @ residual
        while True:
            damped = information + damping * np.diag(np.diag(information) + 1e-12)
            step = -np.linalg.solve(damped, gradient)
            trial = x + step
            try:
                trial_change = predictor.path_change(trial)
            except ConvergenceError:
                trial_change = None
            if trial_change is not None:
                trial_residual = (predictor.project(
                    predictor.measured_m - predictor.predict(trial, trial_change)) / sigma).ravel()
                trial_cost = float(trial_residual @ trial_residual)
                if trial_cost <= cost:
                    break
            damping *= 10.0
            if damping > 1e10:
                return x, False, iteration, change
        decrease = cost - trial_cost
        x, cost, change = trial, trial_cost, predictor.path_change(trial, keep=True)
        damping = max(damping / 10.0, 1e-9)
        # Converged when the step is far inside the parameters' own uncertainty.
        if float(step @ information @ step) < 1e-6 or decrease < 1e-9 * max(cost, 1.0):
            return x, True, iteration, change
        residual, jacobian = _residual_and_jacobian(predictor, x, sigma, change)
    return x, False, MAX_ITERATIONS, change


def _lag1_correlation(residual: FloatArray, used: np.ndarray,
                      points: Sequence[FitPoints]) -> float:
    """Pooled lag-1 autocorrelation of the weighted residuals, in time order within each
    experiment and fitted channel; in [0, 0.99]."""
    products = squares = 0.0
    start = 0
    for p in points:
        for channel in (0, 1):
            series = residual[start:start + p.count, channel][used[start:start + p.count,
                                                                   channel]]
            if series.size > 2:
                series = series - series.mean()
                products += float(series[1:] @ series[:-1])
                squares += float(series @ series)
        start += p.count
    if squares <= 0.0:
        return 0.0
    return min(0.99, max(0.0, products / squares))


def _split(values: FloatArray, points: Sequence[FitPoints]) -> dict[str, FloatArray]:
    result, start = {}, 0
    for p in points:
        result[p.experiment] = values[start:start + p.count]
        start += p.count
    return result


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(values**2)))
