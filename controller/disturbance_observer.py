"""The tip-load observer: which unknown tip force explains where the wires say the tip is.

The wire kinematics measure the tip angle (controller.tip_observer: the two wires' path
difference, from pulley angles and tensions) whatever the loads are. The statics model
predicts the tip angle from the tensions the arm feels and the tip load it assumes. Their
difference is what the model does not know: mostly an unknown weight at the tip, plus the
model's own errors. The observer estimates a vertical tip force F that makes the two agree,

    r = a_wire - (a_sol + dA/dT1 (T1 - T1_sol) + dA/dT2 (T2 - T2_sol)),   F += w dt r / (dA/dF),

linearised about the inverse solution the feedforward is using (tip angle a_sol at arm
tensions T_sol, load F), with the measured arm-side tensions T (load cells times the routing
friction estimate). The feedforward then solves the inverse statics *with* F: the tensions it
asks for are the ones the real arm needs, so the tension loop tracks a setpoint that is right
and the target's motion passes straight through the model (no slow loop lags the jog).

Why it is stable (docs/controller.md has the argument in full): r depends on F directly
(dr/dF = -dA/dF, the same sensitivity the update divides by, so the estimate relaxes at w) and
on the measured tensions only through the model's sensitivity error (the plant's dA/dT minus
the model's, |eps| < ~20 % over the plant family), so the coupling through the tension loop
has a loop gain below |eps| < 1 at every frequency. The sensitivities are refreshed every few
cycles from the solution's Hessian (free joints only: a joint on its stop does not move).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from controller.control_types import Pair
from controller.inverse import InverseSolution
from controller.kinematics import FloatArray, joint_positions_m, wire_length_jacobian
from controller.statics import StaticsModel, TipLoad

SMALLEST_LOAD_SENSITIVITY_FRACTION = 0.2  # of the straight arm's: never divide by ~0


@dataclass(frozen=True)
class Sensitivity:
    """How the model's equilibrium at one solution answers small changes.

    tip_per_tension: (dA/dT1, dA/dT2) rad/N; tip_per_force: dA/dF_y rad/N (vertical tip force);
    compliance_m_per_n: 2x2 C = ds/dT, the pulley reel-in per newton at fixed load (m/N).
    """

    tip_per_tension: Pair
    tip_per_force: float
    compliance_m_per_n: FloatArray


def sensitivity_at(model: StaticsModel, theta_rad: FloatArray, tension_n: Pair,
                   load: TipLoad, stop_side: np.ndarray) -> Sensitivity:
    """Sensitivities of the equilibrium theta_rad (N,) at arm tensions (N) and load.

    At equilibrium grad V = 0, so H dtheta = -b_j dT_j + l dF with b_j = d(grad V)/dT_j and
    l_i = x_tip - x_(i-1) the lever of a vertical tip force about pin i; joints on a stop
    (stop_side != 0) are held and drop out.
    """
    steps = sensitivity_steps(model, theta_rad, tension_n, load, stop_side)
    while True:
        result = next(steps)
        if result is not None:
            return result


def sensitivity_steps(model: StaticsModel, theta_rad: FloatArray, tension_n: Pair,
                      load: TipLoad, stop_side: np.ndarray) -> Iterator[Sensitivity | None]:
    """`sensitivity_at` in four slices of similar cost (25-30 us each on a machine whose
    speed unit is 4.6 us), yielding None after the first three: a control loop advances it one
    slice per cycle so that no cycle pays for the whole refresh (a cycle carrying a slice then
    stays inside the update's p99 budget)."""
    free = np.flatnonzero(stop_side == 0)
    compliance = model.arm.wire_compliance_m_per_n * np.eye(2)
    if free.size == 0:
        yield Sensitivity((0.0, 0.0), 0.0, compliance)
        return
    _, hessian = model.gradient_and_hessian(theta_rad, tension_n, load)
    yield None
    tension_rows = np.vstack([model.tension_moment_derivative(theta_rad, 1.0, 0.0),
                              model.tension_moment_derivative(theta_rad, 0.0, 1.0)])
    points = joint_positions_m(theta_rad, model.link_length_m, model.base_angle_rad)
    yield None
    lever = points[-1, 0] - points[:-1, 0]
    rhs = np.vstack([-tension_rows[:, free], lever[free]]).T  # (free, 3)
    path = wire_length_jacobian(theta_rad, model.arm)[:, free]
    yield None
    dtheta = np.linalg.solve(hessian[np.ix_(free, free)], rhs)  # (free, 3)
    tip = dtheta.sum(axis=0)
    compliance = compliance - path @ dtheta[:, :2]
    yield Sensitivity((float(tip[0]), float(tip[1])), float(tip[2]), compliance)


class TipLoadObserver:
    """Integrates the unknown vertical tip force F (N) that reconciles statics and wires.

    bandwidth_hz: w / 2 pi, the rate the estimate relaxes at; limit_n: |F| bound (the largest
    tip force the arm's tension limit can hold, from the model); reference_force_sensitivity:
    dA/dF of the reference pose, whose fraction floors the divisor.
    """

    def __init__(self, bandwidth_hz: float, limit_n: float,
                 reference_force_sensitivity: float) -> None:
        self.gain_per_s = 2.0 * math.pi * bandwidth_hz
        self.limit_n = limit_n
        self._smallest_sensitivity = (SMALLEST_LOAD_SENSITIVITY_FRACTION
                                      * abs(reference_force_sensitivity))
        self.force_n = 0.0
        self.residual_rad = math.nan

    def reset(self) -> None:
        self.force_n = 0.0
        self.residual_rad = math.nan

    def update(self, wire_tip_rad: float, arm_tension_n: Pair, solution: InverseSolution,
               solution_tension_n: Pair, sensitivity: Sensitivity, dt: float,
               hold: bool = False) -> float:
        """The new force estimate (N). `hold` freezes it (invalid tensions, no estimate)."""
        per_t1, per_t2 = sensitivity.tip_per_tension
        predicted = (solution.tip.angle_rad
                     + per_t1 * (arm_tension_n[0] - solution_tension_n[0])
                     + per_t2 * (arm_tension_n[1] - solution_tension_n[1]))
        residual = wire_tip_rad - predicted
        self.residual_rad = residual
        if hold or not math.isfinite(residual):
            return self.force_n
        per_force = max(sensitivity.tip_per_force, self._smallest_sensitivity)
        force = self.force_n + self.gain_per_s * dt * residual / per_force
        self.force_n = max(-self.limit_n, min(self.limit_n, force))
        return self.force_n
