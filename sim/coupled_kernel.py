"""The plant's coupled equilibrium solve in O(N) scalar arithmetic (`sim.equilibrium` states
the problem; `CoupledArm.solve_reference` is the dense projected Newton this one replaces).

Why a second formulation: at N = 9 each numpy call costs about half a microsecond whatever it
computes, and the dense solve spent most of a plant tick in some hundred of them per
iterate. The same projected Newton method (same active set, same Armijo backtracking along
the projection arc, same tolerance) on Python floats and complex numbers costs a fraction.

With u_j = L e^{i a_j} the link vectors, h_j = e^{i theta_j / 2} and k_j the load lever
factors (`StaticsModel.lever_factors`), lever_i = sum_{j>=i} u_j k_j, and c the wires'
coefficient at the arm tensions T = r k max(0, e) (`StaticsModel.wire_coefficient`):

    g_i = kt theta_i + Re(c h_i) + Im(lever_i) - Me
    H = diag(D) + [G_max(i,l)] + sum_taut w_j J_j J_j^T
    D_i = kt - Im(c h_i) / 2,  G_i = Re(lever_i),  w_j = r_j k_j,
    J_j,i = -h0/2 sin(theta_i/2) -+ d/2 cos(theta_i/2)  (wire 1: -, wire 2: +)
    U = kt/2 |theta|^2 - Re(lever_0) - Me a_N + sum_j T_j max(0, e_j) / 2

(Re(lever_0) is W . sum of the link midpoints plus F . p_N; the chord wire energy T . dP
cancels against the spring's, see `sim.equilibrium`.) On the free joints H0 = diag(D) +
[G_max] is still of that form, and as in `controller.tracking_step` it is U (S + C) U^T with
U the upper-triangular ones and S + C tridiagonal: one elimination from the tip inward and
one substitution outward solve H0 y = b for b = g, J_1, J_2 at once. The taut wires' rank-two
term then enters by Woodbury: H^-1 g = a - Y K^-1 J a with a = H0^-1 g, Y = H0^-1 J^T and
K = W^-1 + J Y (2 x 2). H0 alone need not be positive definite (the chord term softens the
joints under high tension; the stiff wires stiffen them back): by Haynsworth's inertia
formula on the bordered matrix [H0 J^T; J -W^-1], H is positive definite exactly when K has
as many negative eigenvalues as the elimination had negative pivots. Where it is not (a
strongly compressive load), or a pivot vanishes, the step declines and the caller hands the
solve to the dense reference, which shifts the Newton matrix.
"""

from __future__ import annotations

import cmath
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from controller.forward import (
    ACTIVE_MARGIN_RAD,
    ARMIJO_SLOPE,
    GRADIENT_TOLERANCE_NM,
    ROUNDOFF,
)
from controller.statics import StaticsModel, TipLoad

MAX_ITERATIONS = 50
MAX_BACKTRACKS = 40
Pair = Sequence[float] | NDArray[np.float64]  # (wire 1, wire 2)


class WireState:
    """The pulley-side inputs of one solve, as Python floats: reel-in s_j (m), friction
    ratio r_j, spring stiffness k_j (N/m) and slack offset (m), wire 1 then wire 2."""

    __slots__ = ("ratio", "reel_in_m", "slack_m", "stiffness_n_per_m")

    def __init__(self, reel_in_m: Pair, ratio: Pair, stiffness_n_per_m: Pair,
                 slack_m: Pair) -> None:
        self.reel_in_m = (float(reel_in_m[0]), float(reel_in_m[1]))
        self.ratio = (float(ratio[0]), float(ratio[1]))
        self.stiffness_n_per_m = (float(stiffness_n_per_m[0]), float(stiffness_n_per_m[1]))
        self.slack_m = (float(slack_m[0]), float(slack_m[1]))

    def key(self) -> tuple[float, ...]:
        return self.reel_in_m + self.ratio + self.stiffness_n_per_m + self.slack_m


class Pose:
    """The trigonometry of one shape: angles theta_i (rad), half phasors h_i, link vectors
    u_i (m, x + iy), all lists of length N."""

    __slots__ = ("angles", "half", "link")

    def __init__(self, angles: list[float], half: list[complex], link: list[complex]) -> None:
        self.angles = angles
        self.half = half
        self.link = link


class Point:
    """One evaluated iterate: its pose, U (J), g (N*m), D and G (N*m/rad), the stretch e_j
    (m) and spring tensions k_j max(0, e_j) (N), wire 1 then wire 2."""

    __slots__ = ("diagonal", "dot", "energy", "gradient", "pose", "spring_n", "stretch_m")

    def __init__(self, pose: Pose, energy: float, gradient: list[float], diagonal: list[float],
                 dot: list[float], stretch_m: tuple[float, float],
                 spring_n: tuple[float, float]) -> None:
        self.pose = pose
        self.energy = energy
        self.gradient = gradient
        self.diagonal = diagonal
        self.dot = dot
        self.stretch_m = stretch_m
        self.spring_n = spring_n


class KernelResult:
    """The solve's end: the last point, iterations used, the largest free gradient left."""

    __slots__ = ("iterations", "point", "residual_nm")

    def __init__(self, point: Point, iterations: int, residual_nm: float) -> None:
        self.point = point
        self.iterations = iterations
        self.residual_nm = residual_nm


class CoupledKernel:
    """Scalar evaluation and projected Newton solve of one plant arm (chord wires)."""

    def __init__(self, model: StaticsModel) -> None:
        self.model = model
        self.link_count = model.link_count
        self._stiffness = model.stiffness
        self._half_spacing = model.half_spacing_m
        self._half_gap = model.half_gap_m
        self._link_m = model.link_length_m
        self._base = cmath.exp(1j * model.base_angle_rad)
        self._base_angle = model.base_angle_rad
        self.lower_rad, self.upper_rad = model.stop_band_rad  # uniform stops (or +-inf)
        self._all_joints = list(range(self.link_count))  # read only

    def pose(self, angles: list[float]) -> Pose:
        """The pose of joint angles (N,) rad, link by link from the base."""
        exp = cmath.exp
        length = self._link_m
        direction = self._base
        halves: list[complex] = []
        links: list[complex] = []
        for angle in angles:
            half = exp(0.5j * angle)
            direction *= half * half
            halves.append(half)
            links.append(length * direction)
        return Pose(angles, halves, links)

    def evaluate(self, pose: Pose, wires: WireState, factors: Sequence[complex],
                 couple_nm: float) -> Point:
        """U, g, D and G at `pose` for the wires and the load (lever factors, couple)."""
        n = self.link_count
        half_sum = sum(pose.half)
        symmetric = 2.0 * self._half_gap * (half_sum.real - n)
        antisymmetric = -2.0 * self._half_spacing * half_sum.imag
        reel1, reel2 = wires.reel_in_m
        slack1, slack2 = wires.slack_m
        stretch1 = reel1 + symmetric + antisymmetric - slack1
        stretch2 = reel2 + symmetric - antisymmetric - slack2
        k1, k2 = wires.stiffness_n_per_m
        spring1 = k1 * stretch1 if stretch1 > 0.0 else 0.0
        spring2 = k2 * stretch2 if stretch2 > 0.0 else 0.0
        tension1 = wires.ratio[0] * spring1
        tension2 = wires.ratio[1] * spring2
        coefficient = complex(-(tension1 - tension2) * self._half_spacing,
                              (tension1 + tension2) * self._half_gap)
        stiffness = self._stiffness
        angles, halves, links = pose.angles, pose.half, pose.link
        gradient = [0.0] * n
        diagonal = [0.0] * n
        dot = [0.0] * n
        lever = 0j
        squares = 0.0
        for i in range(n - 1, -1, -1):
            lever += links[i] * factors[i]
            angle = angles[i]
            wire = coefficient * halves[i]
            gradient[i] = stiffness * angle + wire.real + lever.imag - couple_nm
            diagonal[i] = stiffness - 0.5 * wire.imag
            dot[i] = lever.real
            squares += angle * angle
        tip_angle = self._base_angle + sum(angles)
        energy = (0.5 * stiffness * squares - lever.real - couple_nm * tip_angle
                  + 0.5 * (tension1 * max(stretch1, 0.0) + tension2 * max(stretch2, 0.0)))
        return Point(pose, energy, gradient, diagonal, dot, (stretch1, stretch2),
                     (spring1, spring2))

    def newton_step(self, point: Point, free: list[int], wires: WireState) -> list[float] | None:
        """-H_FF^-1 g_F on the free joints (0 on the others), or None where H_FF is not
        positive definite (or a pivot of H0 vanishes).

        With T = U_t P U_t^T the elimination (P the pivots), x^T T^-1 y is the sum of the
        eliminated x and y over the pivots, so the Woodbury products J . H0^-1 b come out of
        the elimination itself and one substitution, of g - J^T beta, gives the step.
        """
        half_gap, half_spacing = self._half_gap, self._half_spacing
        halves, gradient = point.pose.half, point.gradient
        diagonal, dot = point.diagonal, point.dot
        # Eliminated rows from the tip inward: (1 / pivot, y_g, y_1, y_2, D).
        rows: list[tuple[float, float, float, float, float]] = []
        next_d = next_dot = next_g = next_1 = next_2 = 0.0
        inverse_pivot = last_g = last_1 = last_2 = 0.0
        j1a = j1y1 = j1y2 = j2a = j2y2 = 0.0
        negative_pivots = 0
        for i in reversed(free):
            d = diagonal[i]
            lever_dot = dot[i]
            half = halves[i]
            sine_part = -half_gap * half.imag
            cosine_part = half_spacing * half.real
            jac1 = sine_part - cosine_part
            jac2 = sine_part + cosine_part
            g = gradient[i]
            factor = next_d * inverse_pivot
            entry = d + next_d + lever_dot - next_dot - factor * next_d
            if not entry > 0.0:
                if not abs(entry) > 1e-12 * (abs(d) + next_d * next_d * abs(inverse_pivot)):
                    return None  # singular, or NaN
                negative_pivots += 1
            value_g = g - next_g + factor * last_g
            value_1 = jac1 - next_1 + factor * last_1
            value_2 = jac2 - next_2 + factor * last_2
            inverse_pivot = 1.0 / entry
            scaled_1 = value_1 * inverse_pivot
            scaled_2 = value_2 * inverse_pivot
            j1a += scaled_1 * value_g
            j1y1 += scaled_1 * value_1
            j1y2 += scaled_1 * value_2
            j2a += scaled_2 * value_g
            j2y2 += scaled_2 * value_2
            rows.append((inverse_pivot, value_g, value_1, value_2, d))
            next_d, next_dot, next_g, next_1, next_2 = d, lever_dot, g, jac1, jac2
            last_g, last_1, last_2 = value_g, value_1, value_2
        weights = _woodbury_weights(point, wires, j1a, j1y1, j1y2, j2a, j2y2, negative_pivots)
        if weights is None:
            return None
        beta1, beta2 = weights
        # Substitution from the base outward: z_p = (v_p + D_p z_{p-1}) / pivot_p for
        # v = y_g - beta . y_J, and the step -H^-1 g = -(z_p - z_{p-1}).
        step = [0.0] * self.link_count
        previous = 0.0
        for i, (inverse_pivot, value_g, value_1, value_2, d) in zip(
                free, reversed(rows), strict=True):
            partial = (value_g - beta1 * value_1 - beta2 * value_2 + d * previous) * inverse_pivot
            step[i] = previous - partial
            previous = partial
        return step

    def solve(self, start: Pose, wires: WireState, load: TipLoad,
              tolerance_nm: float = GRADIENT_TOLERANCE_NM) -> KernelResult | None:
        """Projected Newton from `start` (inside the stops); None: hand over to the dense
        reference (H0 not positive definite at some iterate)."""
        factors = self.model.lever_factors(load)
        couple = load.me_nm
        point = self.evaluate(start, wires, factors, couple)
        residual = 0.0
        iteration = 0
        for iteration in range(MAX_ITERATIONS + 1):
            free, residual = self._free_joints(point)
            if residual <= tolerance_nm or iteration == MAX_ITERATIONS:
                break
            step = self.newton_step(point, free, wires)
            if step is None:
                return None
            accepted = self._armijo(point, step, wires, factors, couple)
            if accepted is None:
                break  # no decrease representable: at the minimum to round-off
            point = accepted
        return KernelResult(point, iteration, residual)

    def _free_joints(self, point: Point) -> tuple[list[int], float]:
        """The joints not held at a stop (at a bound and pushed outward by U), and the
        largest |g| among them."""
        angles, gradient = point.pose.angles, point.gradient
        low = self.lower_rad + ACTIVE_MARGIN_RAD
        high = self.upper_rad - ACTIVE_MARGIN_RAD
        if low < min(angles) and max(angles) < high:
            top, bottom = max(gradient), min(gradient)
            return self._all_joints, top if top > -bottom else -bottom
        free: list[int] = []
        residual = 0.0
        for i, (angle, g) in enumerate(zip(angles, gradient, strict=True)):
            if (angle <= low and g > 0.0) or (angle >= high and g < 0.0):
                continue
            free.append(i)
            residual = max(residual, abs(g))
        return free, residual

    def _armijo(self, point: Point, step: list[float], wires: WireState,
                factors: Sequence[complex], couple_nm: float) -> Point | None:
        """Backtrack along the projection arc clip(theta + t step) until U drops enough."""
        lower, upper = self.lower_rad, self.upper_rad
        angles, gradient = point.pose.angles, point.gradient
        energy = point.energy
        slack = ROUNDOFF * max(1.0, abs(energy))
        scale = 1.0
        for _ in range(MAX_BACKTRACKS):
            trial = [angle + scale * move for angle, move in zip(angles, step, strict=True)]
            if not lower <= min(trial) or not max(trial) <= upper:
                trial = [lower if angle < lower else upper if angle > upper else angle
                         for angle in trial]
            decrease = 0.0
            for g, new, old in zip(gradient, trial, angles, strict=True):
                decrease += g * (new - old)
            candidate = self.evaluate(self.pose(trial), wires, factors, couple_nm)
            if -decrease <= slack or candidate.energy <= energy + ARMIJO_SLOPE * decrease:
                return candidate
            scale *= 0.5
        return None


def _woodbury_weights(point: Point, wires: WireState, j1a: float, j1y1: float, j1y2: float,
                      j2a: float, j2y2: float, negative_pivots: int,
                      ) -> tuple[float, float] | None:
    """beta = K^-1 J a over the taut wires, K = W^-1 + J H0^-1 J^T (zero for slack ones);
    None unless K has `negative_pivots` negative eigenvalues (H not positive definite)."""
    weight1 = wires.ratio[0] * wires.stiffness_n_per_m[0]
    weight2 = wires.ratio[1] * wires.stiffness_n_per_m[1]
    taut1 = point.stretch_m[0] > 0.0 and weight1 > 0.0
    taut2 = point.stretch_m[1] > 0.0 and weight2 > 0.0
    if taut1 and taut2:
        k11 = 1.0 / weight1 + j1y1
        k22 = 1.0 / weight2 + j2y2
        determinant = k11 * k22 - j1y2 * j1y2
        if determinant > 0.0:
            negative = 2 if k11 < 0.0 else 0
        elif determinant < 0.0:
            negative = 1
        else:
            return None
        if negative != negative_pivots:
            return None
        return ((k22 * j1a - j1y2 * j2a) / determinant,
                (k11 * j2a - j1y2 * j1a) / determinant)
    if taut1 or taut2:
        k_self, j_a = (1.0 / weight1 + j1y1, j1a) if taut1 else (1.0 / weight2 + j2y2, j2a)
        if (1 if k_self < 0.0 else 0) != negative_pivots or k_self == 0.0:
            return None
        return (j_a / k_self, 0.0) if taut1 else (0.0, j_a / k_self)
    return (0.0, 0.0) if negative_pivots == 0 else None
