"""Kinematics of the planar arm: joint angles -> link poses, wire paths and pulley angles.

Conventions (shared/model-notes.md): origin at joint 1, x along the resting arm, y up, angles
counter-clockwise positive. Joint i turns link i against link i-1; link i runs from p_{i-1} to
p_i = p_{i-1} + L (cos a_i, sin a_i) with a_i = a_0 + theta_1 + ... + theta_i (paper Eq. 1).
Wire 1 is the upper wire (hole offset +d/2), wire 2 the lower (-d/2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.config import ArmConfig

FloatArray = NDArray[np.float64]


def as_joint_angles(theta_rad: ArrayLike, link_count: int) -> FloatArray:
    """Validate and copy joint angles: shape (N,), finite, radians."""
    theta = np.asarray(theta_rad, dtype=np.float64)
    if theta.shape != (link_count,):
        raise ValueError(f"theta_rad must have shape ({link_count},), got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"theta_rad must be finite, got {theta.tolist()}")
    return theta


def link_angles_rad(theta_rad: FloatArray, base_angle_rad: float = 0.0) -> FloatArray:
    """Link orientations a_i = a_0 + sum_{j<=i} theta_j, shape (N,), rad."""
    alpha: FloatArray = np.add.accumulate(theta_rad) + base_angle_rad
    return alpha


def joint_positions_m(
    theta_rad: FloatArray, link_length_m: float, base_angle_rad: float = 0.0
) -> FloatArray:
    """Pin positions p_0 .. p_N (p_0 = origin, p_N = tip), shape (N+1, 2), m."""
    alpha = link_angles_rad(theta_rad, base_angle_rad)
    points = np.zeros((alpha.size + 1, 2))
    points[1:, 0] = np.cumsum(np.cos(alpha)) * link_length_m
    points[1:, 1] = np.cumsum(np.sin(alpha)) * link_length_m
    return points


_new_instance = object.__new__
_store = object.__setattr__


@dataclass(frozen=True)
class TipPose:
    """Tip position (m) and orientation a_N (rad) in the base frame."""

    x_m: float
    y_m: float
    angle_rad: float

    def as_dict(self) -> dict[str, float]:
        return {"x_m": self.x_m, "y_m": self.y_m, "angle_rad": self.angle_rad}


def tip_pose_of(x_m: float, y_m: float, angle_rad: float) -> TipPose:
    """`TipPose(x_m, y_m, angle_rad)` stored in one step (the inverse update builds one per
    cycle; the frozen dataclass's `__init__` costs three `object.__setattr__` calls)."""
    pose = _new_instance(TipPose)
    _store(pose, "__dict__", {"x_m": x_m, "y_m": y_m, "angle_rad": angle_rad})
    return pose


def tip_pose(theta_rad: FloatArray, arm: ArmConfig) -> TipPose:
    """Tip pose of the arm for joint angles theta_rad, shape (N,)."""
    alpha = link_angles_rad(theta_rad, arm.base_angle_rad)
    tip = complex(np.exp(1j * alpha).sum()) * arm.link_length_m
    return TipPose(x_m=tip.real, y_m=tip.imag, angle_rad=float(alpha[-1]))


def wire_chord_lengths_m(theta_rad: FloatArray, offset_m: float, gap_m: float) -> FloatArray:
    """Straight wire chord across each gap, l = h0 cos(t/2) - 2 e sin(t/2), shape (N,), m.

    `offset_m` is the hole offset e from the neutral axis (+d/2 upper wire, -d/2 lower).
    """
    half = 0.5 * theta_rad
    return gap_m * np.cos(half) - 2.0 * offset_m * np.sin(half)


def wire_length_change_m(theta_rad: FloatArray, arm: ArmConfig) -> FloatArray:
    """In-arm path length change of wire 1 (upper) and wire 2 (lower), shape (2,), m.

    Always the exact chord geometry: this is where the wire physically runs, whichever torque
    model (`ideal` or `chord`) the statics use. Negative means the wire path got shorter.
    """
    half_sum = complex(np.exp(0.5j * theta_rad).sum())
    return np.array(wire_length_change_from_half_sum(half_sum, theta_rad.size, arm))


def wire_length_change_from_half_sum(half_sum: complex, joint_count: int,
                                     arm: ArmConfig) -> tuple[float, float]:
    """`wire_length_change_m` (wire 1, wire 2) in m from sum_i exp(i theta_i / 2) over N joints
    (cos sum + i sin sum), as Python floats: the per-cycle update already holds the sum."""
    symmetric = arm.joint_gap_m * (half_sum.real - joint_count)
    antisymmetric = -arm.wire_spacing_m * half_sum.imag
    return symmetric + antisymmetric, symmetric - antisymmetric


def wire_length_jacobian(theta_rad: FloatArray, arm: ArmConfig) -> FloatArray:
    """d(wire_length_change_m)/d(theta), shape (2, N), m/rad (exact chord geometry)."""
    half = 0.5 * theta_rad
    symmetric = -0.5 * arm.joint_gap_m * np.sin(half)
    antisymmetric = -0.5 * arm.wire_spacing_m * np.cos(half)
    return np.vstack([symmetric + antisymmetric, symmetric - antisymmetric])


def paper_eq2_length_change_m(theta_rad: FloatArray, arm: ArmConfig) -> FloatArray:
    """The paper's Eq. 2 as printed: its "dL1" is our lower wire, "dL2" our upper, shape (2,)."""
    physical = wire_length_change_m(theta_rad, arm)
    return physical[::-1].copy()


def pulley_reel_in_m(
    wire_length_change: FloatArray, tension_n: FloatArray, arm: ArmConfig
) -> FloatArray:
    """Wire each motor pulley must have reeled in, s_j = -dP_j + T_j l / (E A), shape (2,), m.

    The path shortening plus the elastic stretch of the free wire at tension T_j (what the
    load cell feels). Zero for the straight arm with slack, unstretched wires.
    """
    reel_in: FloatArray = np.multiply(tension_n, arm.wire_compliance_m_per_n)
    reel_in -= wire_length_change
    return reel_in


def pulley_angle_rad(reel_in_m: FloatArray, arm: ArmConfig) -> FloatArray:
    """Pulley angle of each motor for a reel-in length, shape (2,), rad."""
    angle: FloatArray = np.divide(reel_in_m, arm.pulley_radius_m)
    return angle


def constant_curvature_tip(
    theta_uniform_rad: float, link_count: int, link_length_m: float
) -> tuple[float, float]:
    """Tip (x, y) when every joint turns by the same angle (paper Eq. 8, corrected).

    x = R cos((N+1)t/2) sin(N t/2), y = R sin((N+1)t/2) sin(N t/2), R = L / sin(t/2).
    """
    n = link_count
    t = theta_uniform_rad
    if abs(t) < 1e-9:
        return n * link_length_m, 0.0
    radius = link_length_m / math.sin(0.5 * t)
    chord_factor = math.sin(0.5 * n * t)
    return (
        radius * math.cos(0.5 * (n + 1) * t) * chord_factor,
        radius * math.sin(0.5 * (n + 1) * t) * chord_factor,
    )


def constant_curvature_guess(tip_x_m: float, tip_y_m: float, link_count: int) -> FloatArray:
    """Initial joint angles for a tip target (paper Eq. 9, corrected), shape (N,), rad.

    With equal joint angles t the tip direction from the base is (N+1) t / 2, so
    a_i0 = 2 i / (N+1) atan2(y, x) and every joint gets t = 2 atan2(y, x) / (N+1).
    """
    theta_uniform = 2.0 * math.atan2(tip_y_m, tip_x_m) / (link_count + 1)
    return np.full(link_count, theta_uniform)
