"""The per-cycle inverse-statics step for a tip-angle target, in O(N) scalar arithmetic.

Why a second formulation: at N = 9 each numpy call costs about half a microsecond whatever it
computes, and the general bordered Newton step of `controller.inverse` spends most of its
time in some fifty of them. The same step on Python floats and complex numbers, using the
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
x_i = z_i - z_{i-1}, and the tip angle's response 1^T x is z_{N-1}. Two loops do it all.
From the tip inward: the suffix sums, the tridiagonal rows and their elimination, and
z_{N-1} for both right-hand sides as a weighted sum of the eliminated ones (so dM is known
before any substitution). From the base outward: the substitution of the combined
right-hand side, and the new pose, link by link. A non-positive pivot means H is not
positive definite: the step declines and the caller takes the general path.
"""

from __future__ import annotations

import cmath
from typing import NamedTuple

import numpy as np

from controller.kinematics import FloatArray
from controller.statics import StaticsModel, TipLoad


class ScalarPose(NamedTuple):
    """The trigonometry of one pose as Python numbers: theta (N,) is the read-only array it
    came from (or, for a stepped pose, was made of its angles), angles its values; half the phasors
    e^{i theta_j/2}; link the link vectors L e^{i a_j} as x + iy (m); the tip angle a_N
    (rad); tip p_N = sum of the links (m); half_sum the phasors' sum (the wire lengths');
    the lowest and highest joint angle (rad), to tell a pose clear of the stops cheaply."""

    theta: FloatArray
    angles: list[float]
    half: list[complex]
    link: list[complex]
    tip_angle_rad: float
    tip: complex
    half_sum: complex
    lowest_rad: float
    highest_rad: float


# One joint's row of the eliminated tridiagonal system: (1 / pivot_i, y_g, y_b, D_i).
_Row = tuple[float, float, float, float]


class TrackingStep(NamedTuple):
    """One step: the new pose (unclipped: stops are the caller's; its theta a new read-only
    array) and moment, and the residuals measured before the step."""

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
        self._no_step: list[_Row] = [(0.0, 0.0, 0.0, 0.0)] * model.link_count

    def pose(self, theta: FloatArray) -> ScalarPose:
        """The pose's trigonometry, from read-only joint angles (N,) rad."""
        return self._pose_after(theta.tolist(), self._no_step, 0.0, theta)

    def _pose_after(self, angles: list[float], rows: list[_Row], delta_moment: float,
                    theta: FloatArray | None) -> ScalarPose:
        """The pose at `angles` less the step x_i = z_i - z_{i-1} that `rows` (from
        `_eliminate`) and dM give, z_i = (y_g + dM y_b + D_i z_{i-1}) / pivot_i (z_{-1} = 0):
        the substitution runs outward from the base with the pose's own chain of links."""
        # rect(1, a/2) is exp(i a/2) to the bit (cmath.exp of a pure imaginary number is
        # cos + i sin as well) without the complex product that forms the exponent.
        rect = cmath.rect
        length = self._link_m
        direction = self._base
        new_angles: list[float] = []
        halves: list[complex] = []
        links: list[complex] = []
        add_angle, add_half, add_link = new_angles.append, halves.append, links.append
        previous = 0.0
        for old_angle, (inverse_pivot, value_g, value_b, diagonal) in zip(
                angles, reversed(rows), strict=True):
            partial = (value_g + delta_moment * value_b + diagonal * previous) * inverse_pivot
            angle = old_angle - (partial - previous)
            previous = partial
            half = rect(1.0, 0.5 * angle)
            direction *= half * half
            add_angle(angle)
            add_half(half)
            add_link(length * direction)
        if theta is None:  # a stepped pose: its angles as a read-only array, for the cache
            theta = np.array(new_angles)
            theta.flags.writeable = False
        return ScalarPose(theta, new_angles, halves, links,
                          self.model.base_angle_rad + sum(new_angles), sum(links), sum(halves),
                          min(new_angles), max(new_angles))

    def step(self, pose: ScalarPose, moment_nm: float, tensions: tuple[float, float],
             tension_rates: tuple[float, float], target_rad: float, load: TipLoad,
             trust_nm: float, moment_limit_nm: float,
             sensitivity_floor: float) -> TrackingStep | None:
        """A bordered Newton step on (theta, M) toward tip angle `target_rad`, or None where
        the Hessian is not positive definite. `tension_rates` is (dT1/dM, dT2/dM); the step
        in M is clamped to +-trust_nm, then M to +-moment_limit_nm (as the general step)."""
        eliminated = self._eliminate(pose, tensions, tension_rates, load)
        if eliminated is None:
            return None
        rows, tip_u, tip_v, residual = eliminated
        # Newton: theta -= u + v dM with u = H^-1 g, v = H^-1 dg/dM; the tip angle moves by
        # -(1^T u + 1^T v dM), which dM sets to cancel the error.
        error = pose.tip_angle_rad - target_rad
        delta_moment = 0.0
        if tip_v * tip_v >= sensitivity_floor:
            delta_moment = (error - tip_u) / tip_v
        delta_moment = max(-trust_nm, min(trust_nm, delta_moment))
        new_moment = max(-moment_limit_nm, min(moment_limit_nm, moment_nm + delta_moment))
        delta_moment = new_moment - moment_nm
        return TrackingStep(self._pose_after(pose.angles, rows, delta_moment, None),
                            new_moment, residual, error)

    def _eliminate(self, pose: ScalarPose, tensions: tuple[float, float],
                   tension_rates: tuple[float, float], load: TipLoad,
                   ) -> tuple[list[_Row], float, float, float] | None:
        """The tridiagonal system eliminated from the tip inward: per joint from the base
        (1 / pivot_i, y_g, y_b, D_i), listed tip first; the tip entries z_{N-1} = 1^T H^-1 r
        for the gradient and for dg/dM; and max |gradient|. None if H is not positive
        definite."""
        model = self.model
        torque = model.wire_coefficient(*tensions)
        rate = model.wire_coefficient(*tension_rates)
        couple = load.me_nm
        stiffness = model.stiffness
        rows: list[_Row] = []
        add_row = rows.append
        lever = 0j
        next_g = next_b = next_d = next_dot = 0.0  # joint i+1's values (0 past the tip)
        inverse_pivot = last_g = last_b = 0.0
        # z_{N-1} = sum_i w_i y_i with w_i = prod_{k>i} (D_k / pivot_k) / pivot_i.
        tip_u = tip_v = 0.0
        weight_product = 1.0
        residual = 0.0
        for angle, half, link, factor_j in zip(
                reversed(pose.angles), reversed(pose.half), reversed(pose.link),
                reversed(model.lever_factors(load)), strict=True):
            lever += link * factor_j
            dot = lever.real
            wire = torque * half
            gradient = stiffness * angle + wire.real + lever.imag - couple
            rate_term = (rate * half).real
            diagonal = stiffness - 0.5 * wire.imag  # d/dtheta Re(c e^{i theta/2})
            if gradient > residual:
                residual = gradient
            elif -gradient > residual:
                residual = -gradient
            # Row i of (S + C) z = U^-1 r, less its coupling -D_{i+1} to the row eliminated
            # before it (none at the tip, where next_d is 0).
            factor = next_d * inverse_pivot
            entry = diagonal + next_d + dot - next_dot - factor * next_d
            value_g = gradient - next_g + factor * last_g
            value_b = rate_term - next_b + factor * last_b
            if not entry > 0.0:
                return None
            inverse_pivot = 1.0 / entry
            weight = weight_product * inverse_pivot
            tip_u += weight * value_g
            tip_v += weight * value_b
            weight_product *= diagonal * inverse_pivot
            add_row((inverse_pivot, value_g, value_b, diagonal))
            next_g, next_b, next_d, next_dot = gradient, rate_term, diagonal, dot
            last_g, last_b = value_g, value_b
        return rows, tip_u, tip_v, residual
