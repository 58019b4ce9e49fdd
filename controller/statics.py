"""Potential energy of the arm, its analytic gradient and Hessian, and the Newton-Euler check.

V(theta) = 1/2 k sum theta_i^2 - sum_k W . c_k - F . p_N - Me a_N + T1 P1(theta) + T2 P2(theta)

with W = m g g_hat the weight of one link at its midpoint c_k, F and Me the tip force and couple
(world frame), and P_j the in-arm length of wire j in the chosen wire model. dV/dtheta_i is
k theta_i minus the moment about pin i of everything distal to the cut (model-notes.md), so the
equilibria with joint stops are the bound-constrained minima of V.

The key identity: d p_k / d theta_i = R90 (p_k - p_{i-1}) for k >= i, so
d(w . p_k)/d theta_i = (p_k - p_{i-1}) x w and d2(w . p_k)/d theta_i d theta_l =
-w . (p_k - p_{max(i,l)-1}). The Hessian is diagonal plus a matrix G[max(i, l)].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller.config import ArmConfig
from controller.kinematics import FloatArray


def _require_finite(name: str, value: float) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number


@dataclass(frozen=True)
class TipLoad:
    """External load at the tip, world frame: force (N) and couple (N*m). +y is up."""

    fex_n: float = 0.0
    fey_n: float = 0.0
    me_nm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fex_n", "fey_n", "me_nm"):
            _require_finite(name, getattr(self, name))


NO_LOAD = TipLoad()


def check_tensions(tension_n: tuple[float, float] | FloatArray) -> tuple[float, float]:
    """Validate wire tensions (T1 upper, T2 lower): two finite, non-negative numbers, N."""
    values = tuple(float(t) for t in np.asarray(tension_n, dtype=np.float64).reshape(-1))
    if len(values) != 2:
        raise ValueError(f"tension_n must hold 2 values (T1, T2), got {len(values)}")
    for name, value in zip(("T1", "T2"), values, strict=True):
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f"{name} must be a finite tension >= 0 N, got {value!r}")
    return values[0], values[1]


class Geometry(NamedTuple):
    """The trigonometry of one pose, shared by everything evaluated there.

    theta (N,) rad (read-only); half_angle exp(i theta/2) (N,); link L exp(i a_k) (N,) complex
    (m), the vector along link k; tip_angle_rad a_N.
    """

    theta: FloatArray
    half_angle: np.ndarray
    link: np.ndarray
    tip_angle_rad: float


class Evaluation(NamedTuple):
    """One evaluation of the arm's statics at joint angles theta (N,).

    energy V (J); gradient dV/dtheta (N,) N*m; hessian (N, N) N*m/rad or None; tip p_N as a
    complex number x + iy (m); tip_lever p_N - p_{i-1} (N,) complex (m), so that
    d p_N / d theta_i = 1j * tip_lever[i]; tip_angle_rad a_N; half_angle exp(i theta/2) (N,);
    tension_derivative d(dV/dtheta)/ds (N,) N*m for the tension rates asked for, or None.
    """

    energy: float
    gradient: FloatArray
    hessian: FloatArray | None
    tip: complex
    tip_lever: np.ndarray
    tip_angle_rad: float
    half_angle: np.ndarray
    tension_derivative: FloatArray | None = None


def _suffix_sum_matrices(link_count: int) -> tuple[FloatArray, FloatArray]:
    """(A, B), each (N, N): with u the link vectors, A @ u = sum_{k>=i} (c_k - p_{i-1}) (the
    lever of the distal link weights about pin i) and B @ u = p_N - p_{i-1} (the tip's)."""
    index = np.arange(link_count)
    distal = index[None, :] >= index[:, None]
    gravity = np.where(distal, (link_count - 0.5) - index[None, :], 0.0)
    return gravity, distal.astype(np.float64)


class StaticsModel:
    """The arm's statics, precomputed from an `ArmConfig` for fast repeated evaluation.

    All methods take joint angles `theta` of shape (N,) in rad and tensions (T1, T2) in N.
    """

    def __init__(self, arm: ArmConfig, wire_model: str | None = None) -> None:
        self.arm = arm
        self.wire_model = wire_model or arm.wire_model
        if self.wire_model not in ("ideal", "chord"):
            raise ValueError(f"wire_model must be 'ideal' or 'chord', got {self.wire_model!r}")
        self.link_count = arm.link_count
        self.link_length_m = arm.link_length_m
        self.stiffness = arm.joint_stiffness
        self.half_spacing_m = 0.5 * arm.wire_spacing_m
        self.half_gap_m = 0.5 * arm.joint_gap_m
        self.weight_n = arm.link_weight_n * np.asarray(arm.gravity_direction, dtype=np.float64)
        self.base_angle_rad = arm.base_angle_rad
        limit = arm.joint_stop_rad if arm.joint_stops_enabled else math.inf
        self.lower_rad = np.full(self.link_count, -limit)
        self.upper_rad = np.full(self.link_count, limit)
        # Any joint angle outside this band may be past its stop (the stops are uniform).
        self.stop_band_rad = (float(self.lower_rad.max()), float(self.upper_rad.min()))
        index = np.arange(self.link_count)
        self._max_index = np.maximum.outer(index, index)
        self._base_link = self.link_length_m * complex(math.cos(self.base_angle_rad),
                                                       math.sin(self.base_angle_rad))
        weight = self.weight_n
        self._weight_c_conj = complex(weight[0], -weight[1])
        self._gravity_matrix, self._tip_matrix = _suffix_sum_matrices(self.link_count)
        self._midpoint_weights = self._gravity_matrix[0].copy()  # sum_k c_k = A[0] @ u
        self._lever_key: tuple[float, float] | None = None
        self._lever_matrix = np.empty((2 * self.link_count, self.link_count), dtype=complex)
        self._lever_factors: list[complex] = []

    # -- evaluation ---------------------------------------------------------------------------
    # Points are complex numbers x + iy: a x b = Im(conj(a) b) and a . b = Re(conj(a) b). Every
    # lever arm is a fixed linear map of the link vectors, so one matrix product gives them all;
    # on N = 9 the solver's cost is numpy's per-call overhead, so calls are what is counted.
    def geometry(self, theta: FloatArray) -> Geometry:
        """The pose's half-angle phasors, link vectors and tip angle, for `evaluate_geometry`."""
        half = np.exp(0.5j * theta)
        # exp(i a_k) as a running product of exp(i theta_j) (no cumulative sum, no second exp).
        link = np.multiply.accumulate(half * half)
        link *= self._base_link
        return Geometry(theta, half, link, self.base_angle_rad + sum(theta.tolist()))

    def _levers(self, load: TipLoad) -> np.ndarray:
        """[conj(W) A + conj(F) B; B], (2N, N) complex: times u, the moment arms' cross and dot
        products with the loads (first N), and the tip levers (last N). Cached per tip force."""
        key = (load.fex_n, load.fey_n)
        if key != self._lever_key:
            n = self.link_count
            self._lever_matrix[:n] = (self._gravity_matrix * self._weight_c_conj
                                      + self._tip_matrix * complex(load.fex_n, -load.fey_n))
            self._lever_matrix[n:] = self._tip_matrix
            self._lever_factors = self._lever_matrix[0].tolist()
            self._lever_key = key
        return self._lever_matrix

    def lever_factors(self, load: TipLoad) -> list[complex]:
        """k_j = (N - j - 1/2) conj(W) + conj(F), j = 0..N-1 (0-based): the lever of the loads
        about pin i is sum_{j>=i} u_j k_j, its real part the dot products with the loads and its
        imaginary part their moment (row 0 of the lever matrix, as Python numbers)."""
        self._levers(load)
        return self._lever_factors

    def evaluate(
        self, theta: FloatArray, tensions: tuple[float, float], load: TipLoad,
        with_hessian: bool = True, with_energy: bool = True,
    ) -> Evaluation:
        """Energy (nan unless with_energy), gradient and (optionally) Hessian at theta, with
        the tip geometry."""
        return self.evaluate_geometry(self.geometry(theta), tensions, load,
                                      with_hessian, with_energy)

    def evaluate_geometry(
        self, geometry: Geometry, tensions: tuple[float, float], load: TipLoad,
        with_hessian: bool = True, with_energy: bool = True,
        tension_rates: tuple[float, float] | None = None,
    ) -> Evaluation:
        """`evaluate` at a pose whose `geometry` is already known; with `tension_rates`
        (dT1/ds, dT2/ds) also d(dV/dtheta)/ds, as `tension_moment_derivative` gives it."""
        theta, half, link, tip_angle = geometry
        n = self.link_count
        levers_and_tip = self._levers(load) @ link
        # conj(W) z has real part z . W and imaginary part z x W (likewise for F).
        levers = levers_and_tip[:n]
        tip_lever = levers_and_tip[n:]
        tip = complex(tip_lever[0])  # p_N - p_0, with p_0 at the origin
        # Every wire term is Re(c exp(i theta/2)) for a complex c.
        torque_coefficient = self.wire_coefficient(*tensions)
        gradient = (half * torque_coefficient).real
        gradient += levers.imag
        gradient += self.stiffness * theta
        if load.me_nm != 0.0:
            gradient -= load.me_nm
        energy = math.nan
        if with_energy:
            energy = self._energy(geometry, torque_coefficient, tip, load)
        hessian = None
        if with_hessian:
            hessian = levers.real[self._max_index]
            diagonal = (half * (0.5j * torque_coefficient)).real  # d/dtheta of the torque term
            diagonal += self.stiffness
            hessian.ravel()[:: n + 1] += diagonal
        tension_derivative = None
        if tension_rates is not None:
            tension_derivative = (half * self.wire_coefficient(*tension_rates)).real
        return Evaluation(energy, gradient, hessian, tip, tip_lever, tip_angle, half,
                          tension_derivative)

    def wire_coefficient(self, t1: float, t2: float) -> complex:
        """c with -tau_i = Re(c exp(i theta_i / 2)) for tensions (T1, T2): the wires' couple
        (T1 - T2) d/2 cos(theta/2) plus, in the chord model, (T1 + T2) h0/2 sin(theta/2)."""
        sum_term = (t1 + t2) * self.half_gap_m if self.wire_model == "chord" else 0.0
        return complex(-(t1 - t2) * self.half_spacing_m, sum_term)

    def _energy(self, geometry: Geometry, torque_coefficient: complex, tip: complex,
                load: TipLoad) -> float:
        """V at the pose, J."""
        theta, half, link, tip_angle = geometry
        half_sum = complex(sum(half.tolist()))
        # The wire energy integrates Re(c e^{i t/2}) dt from 0: Re(-2i c (e^{i theta/2} - 1)).
        wire_energy = (-2j * torque_coefficient * (half_sum - self.link_count)).real
        midpoint_sum = complex(self._midpoint_weights @ link)
        return (
            0.5 * self.stiffness * float(theta @ theta)
            - (self._weight_c_conj * midpoint_sum).real
            - load.fex_n * tip.real - load.fey_n * tip.imag
            - load.me_nm * tip_angle
            + wire_energy
        )

    def energy(self, theta: FloatArray, tensions: tuple[float, float], load: TipLoad) -> float:
        """V(theta), J."""
        return self.evaluate(theta, tensions, load, with_hessian=False).energy

    def gradient(
        self, theta: FloatArray, tensions: tuple[float, float], load: TipLoad
    ) -> FloatArray:
        """dV/dtheta = k theta - tau(theta) - external moment, shape (N,), N*m."""
        return self.evaluate(theta, tensions, load, with_hessian=False, with_energy=False).gradient

    def gradient_and_hessian(
        self, theta: FloatArray, tensions: tuple[float, float], load: TipLoad
    ) -> tuple[FloatArray, FloatArray]:
        """(dV/dtheta shape (N,) N*m, d2V/dtheta2 shape (N, N) N*m/rad), symmetric."""
        evaluation = self.evaluate(theta, tensions, load)
        assert evaluation.hessian is not None
        return evaluation.gradient, evaluation.hessian

    def wire_torque_nm(self, theta: FloatArray, t1: float, t2: float) -> FloatArray:
        """Moment of the two cut wires about each pin, tau_i, shape (N,), N*m."""
        torque: FloatArray = -(np.exp(0.5j * theta) * self.wire_coefficient(t1, t2)).real
        return torque

    def tension_moment_derivative(self, theta: FloatArray, dt1: float, dt2: float) -> FloatArray:
        """d(dV/dtheta)/ds when the tensions move as (dT1/ds, dT2/ds), shape (N,)."""
        return -self.wire_torque_nm(theta, dt1, dt2)


def newton_euler_residual_nm(
    theta: FloatArray, tensions: tuple[float, float], load: TipLoad, arm: ArmConfig,
    wire_model: str | None = None,
) -> FloatArray:
    """k theta_i minus the moment about pin i of all forces on links i..N, by explicit geometry.

    Independent of `StaticsModel`: builds the wire holes in the world frame, the chord force of
    each cut wire, the link weights and the tip load, and takes moments with cross products.
    Zero at a free equilibrium. The `ideal` model replaces the cut wire forces by the paper's
    idealised couple (T1 - T2) d/2 cos(theta_i / 2) with the axial resultant through the pin.
    """
    model = wire_model or arm.wire_model
    n = arm.link_count
    length = arm.link_length_m
    alpha = arm.base_angle_rad + np.cumsum(theta)
    alpha_prev = np.concatenate([[arm.base_angle_rad], alpha[:-1]])
    pins = np.zeros((n + 1, 2))
    for i in range(n):
        pins[i + 1] = pins[i] + length * np.array([math.cos(alpha[i]), math.sin(alpha[i])])
    weight = arm.link_weight_n * np.asarray(arm.gravity_direction)
    force = np.array([load.fex_n, load.fey_n])
    residual = np.zeros(n)
    for i in range(n):
        pin = pins[i]
        moment = load.me_nm + _cross(pins[-1] - pin, force)
        for k in range(i, n):
            midpoint = 0.5 * (pins[k] + pins[k + 1])
            moment += _cross(midpoint - pin, weight)
        if model == "ideal":
            moment += (tensions[0] - tensions[1]) * 0.5 * arm.wire_spacing_m * math.cos(
                0.5 * theta[i])
        else:
            for tension, offset in zip(tensions, arm.wire_offsets_m, strict=True):
                moment += _cut_wire_moment(pin, alpha_prev[i], alpha[i], offset, tension, arm)
        residual[i] = arm.joint_stiffness * theta[i] - moment
    return residual


def _cross(a: FloatArray, b: FloatArray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _cut_wire_moment(
    pin: FloatArray, alpha_prev: float, alpha_next: float, offset: float, tension: float,
    arm: ArmConfig,
) -> float:
    """Moment about `pin` of a wire pulling the distal face's hole toward the proximal one."""
    half_gap = 0.5 * arm.joint_gap_m

    def hole(angle: float, axial: float) -> FloatArray:
        axis = np.array([math.cos(angle), math.sin(angle)])
        normal = np.array([-math.sin(angle), math.cos(angle)])
        point: FloatArray = pin + axial * axis + offset * normal
        return point

    proximal_hole = hole(alpha_prev, -half_gap)
    distal_hole = hole(alpha_next, half_gap)
    chord = proximal_hole - distal_hole
    return _cross(distal_hole - pin, tension * chord / np.linalg.norm(chord))
