"""The per-cycle inverse-statics step for a tip-angle target, in O(N) scalar arithmetic.

Why a second formulation: at N = 9 each numpy call costs about half a microsecond whatever it
computes, and the general bordered Newton step of `controller.inverse` spends most of its
~33 µs in some fifty of them. The same step on Python floats and complex numbers, using the
structure of the Hessian, costs a fraction of that; the control loop runs it every cycle. The
general step stays the reference: it serves position targets, joints at a stop and a
Hessian that is not positive definite, and tests check that the two agree to round-off.

The equations are those of `controller.statics` (see its docstring): with u_j the link
vectors, T_i = sum_{j>=i} u_j the tip lever and A_i = sum_{j>=i} (N - j - 1/2) u_j the lever
of the distal weights about pin i (0-based),

    g_i = dV/dtheta_i = k theta_i + Re(c e^{i theta_i/2}) + A_i x W + T_i x F - Me
    H = diag(D) + [G_max(i,l)],  D_i = k + Re(c i/2 e^{i theta_i/2}),  G_i = A_i . W + T_i . F

with c the wires' complex coefficient (`StaticsModel.wire_coefficient`); the two lever
sums are one complex suffix sum, sum_{j>=i} u_j k_j (`StaticsModel.lever_factors`), whose
real part is G_i and imaginary part the moment A_i x W + T_i x F. With U the
upper-triangular matrix of ones, [G_max(i,l)] = U diag(G_i - G_{i+1}) U^T, so
H = U (S + C) U^T where S = U^-1 diag(D) U^-T is tridiagonal: diagonal D_i + D_{i+1},
off-diagonal -D_{i+1}. H x = r is then z = (S + C)^-1 U^-1 r (U^-1 r_i = r_i - r_{i+1}) and
x_i = z_i - z_{i-1}, and the tip angle's response 1^T x is z_{N-1}. The suffix sums, the
tridiagonal system and its elimination (from the tip inward) share one loop; substitution
runs outward, and the last loop builds the new pose. A non-positive pivot means H is not
positive definite: the step declines and the caller takes the general path.
"""

from __future__ import annotations

import cmath
from typing import NamedTuple

from controller.kinematics import FloatArray
from controller.statics import StaticsModel, TipLoad


class ScalarPose(NamedTuple):
    """The trigonometry of one pose as Python numbers: theta (N,) is the read-only array it
    came from (None until the caller makes it), angles its values; half the phasors
    e^{i theta_j/2}; link the link vectors L e^{i a_j} as x + iy (m); the tip angle a_N
    (rad); tip p_N = sum of the links (m); half_sum the phasors' sum (the wire lengths')."""

    theta: FloatArray | None
    angles: list[float]
    half: list[complex]
    link: list[complex]
    tip_angle_rad: float
    tip: complex
    half_sum: complex


class TrackingStep(NamedTuple):
    """One step: the new pose (unclipped: stops are the caller's) and moment, and the
    residuals measured before the step."""

    pose: ScalarPose
    moment_nm: float
    equilibrium_residual_nm: float
    target_error: float


class TrackingKernel:
    """Scalar evaluation and bordered Newton step of one arm's statics (free joints)."""

    def __init__(self, model: StaticsModel) -> None:
        self.model = model
        self._link_m = model.link_length_m
        self._base = cmath.exp(1j * model.base_angle_rad)

    def pose(self, theta: FloatArray) -> ScalarPose:
        """The pose's trigonometry, from read-only joint angles (N,) rad."""
        return self._pose_of(theta.tolist(), theta)

    def _pose_of(self, angles: list[float], theta: FloatArray | None) -> ScalarPose:
        half, link = [], []
        direction = self._base
        length = self._link_m
        for angle in angles:
            phasor = cmath.exp(0.5j * angle)
            direction *= phasor * phasor
            half.append(phasor)
            link.append(length * direction)
        tip_angle = self.model.base_angle_rad + sum(angles)
        return ScalarPose(theta, angles, half, link, tip_angle, sum(link), sum(half))

    def step(self, pose: ScalarPose, moment_nm: float, tensions: tuple[float, float],
             tension_rates: tuple[float, float], target_rad: float, load: TipLoad,
             trust_nm: float, moment_limit_nm: float,
             sensitivity_floor: float) -> TrackingStep | None:
        """A bordered Newton step on (theta, M) toward tip angle `target_rad`, or None where
        the Hessian is not positive definite. `tension_rates` is (dT1/dM, dT2/dM); the step
        in M is clamped to +-trust_nm, then M to +-moment_limit_nm (as the general step)."""
        solved = self._solve(pose, tensions, tension_rates, load)
        if solved is None:
            return None
        partial_u, partial_v, residual = solved
        # Newton: theta -= u + v dM with u = H^-1 g, v = H^-1 dg/dM; the tip angle moves by
        # -(1^T u + 1^T v dM), which dM sets to cancel the error.
        error = pose.tip_angle_rad - target_rad
        tip_response = partial_v[-1]
        delta_moment = 0.0
        if tip_response * tip_response >= sensitivity_floor:
            delta_moment = (error - partial_u[-1]) / tip_response
        delta_moment = max(-trust_nm, min(trust_nm, delta_moment))
        new_moment = max(-moment_limit_nm, min(moment_limit_nm, moment_nm + delta_moment))
        delta_moment = new_moment - moment_nm
        new_pose = self._stepped_pose(pose.angles, partial_u, partial_v, delta_moment)
        return TrackingStep(new_pose, new_moment, residual, error)

    def _stepped_pose(self, angles: list[float], partial_u: list[float],
                      partial_v: list[float], delta_moment: float) -> ScalarPose:
        """The pose at theta - (u + v dM), with x_i = z_i - z_{i-1}."""
        new_angles = []
        previous = 0.0
        for angle, z_u, z_v in zip(angles, partial_u, partial_v, strict=True):
            partial = z_u + z_v * delta_moment
            new_angles.append(angle - (partial - previous))
            previous = partial
        return self._pose_of(new_angles, None)

    def _solve(self, pose: ScalarPose, tensions: tuple[float, float],
               tension_rates: tuple[float, float], load: TipLoad,
               ) -> tuple[list[float], list[float], float] | None:
        """(z for the gradient, z for dg/dM, max |gradient|) with z = U^T H^-1 r, whose last
        entry is 1^T H^-1 r; None if H is not positive definite."""
        model = self.model
        torque = model.wire_coefficient(*tensions)
        rate = model.wire_coefficient(*tension_rates)
        torque_slope = 0.5j * torque  # d/dtheta of Re(c e^{i theta/2})
        couple = load.me_nm
        stiffness = model.stiffness
        # Per joint, from the tip inward: pivot, eliminated right-hand sides, D_i (row i
        # couples to z_{i-1} by -D_i).
        pivots: list[float] = []
        reduced_g: list[float] = []
        reduced_b: list[float] = []
        couplings: list[float] = []
        lever = 0j
        next_g = next_b = next_d = next_dot = 0.0  # joint i+1's values (0 past the tip)
        pivot = last_g = last_b = 1.0
        residual = 0.0
        for angle, half, link, factor_j in zip(
                reversed(pose.angles), reversed(pose.half), reversed(pose.link),
                reversed(model.lever_factors(load)), strict=True):
            lever += link * factor_j
            dot = lever.real
            gradient = stiffness * angle + (torque * half).real + lever.imag - couple
            rate_term = (rate * half).real
            diagonal = stiffness + (torque_slope * half).real
            if gradient > residual or -gradient > residual:
                residual = abs(gradient)
            # Row i of (S + C) z = U^-1 r; its coupling to row i+1 is -D_{i+1}.
            entry = diagonal + next_d + dot - next_dot
            value_g = gradient - next_g
            value_b = rate_term - next_b
            if couplings:
                factor = next_d / pivot  # eliminate z_{i+1} (coupling -D_{i+1})
                entry -= factor * next_d
                value_g += factor * last_g
                value_b += factor * last_b
            if not entry > 0.0:
                return None
            pivots.append(entry)
            reduced_g.append(value_g)
            reduced_b.append(value_b)
            couplings.append(diagonal)
            next_g, next_b, next_d, next_dot = gradient, rate_term, diagonal, dot
            pivot, last_g, last_b = entry, value_g, value_b
        # Substitution from the base outward: z_i = (y_i + D_i z_{i-1}) / pivot_i (z_{-1} = 0).
        partial_u, partial_v = [], []
        z_u = z_v = 0.0
        for entry, value_g, value_b, diagonal in zip(
                reversed(pivots), reversed(reduced_g), reversed(reduced_b), reversed(couplings),
                strict=True):
            z_u = (value_g + diagonal * z_u) / entry
            z_v = (value_b + diagonal * z_v) / entry
            partial_u.append(z_u)
            partial_v.append(z_v)
        return partial_u, partial_v, residual
