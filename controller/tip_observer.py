"""The tip angle from the wires: a kinematic estimate and the slow outer loop that uses it.

Tension control alone leaves the shape to the statics, and the real arm's statics differ from
the model (routing friction, stiffness, an unknown tip weight). The wire geometry does not: the
two wires' path lengths differ by dP1 - dP2 = -2 d sum sin(theta_i / 2), whatever the loads.
With the pulley positions and tensions measured, that difference gives the tip angle to a few
per cent (the error of d), and a slow integrator on the tip target makes the arm reach it. The
inner tension loop still tracks the tensions this asks for.
"""

from __future__ import annotations

import math

from controller.config import ArmConfig
from controller.kinematics import FloatArray


def tip_angle_from_wires(reel_in_m: FloatArray | tuple[float, float],
                         tension_n: FloatArray | tuple[float, float],
                         theta_near_rad: FloatArray, arm: ArmConfig) -> float:
    """Tip angle (rad) implied by the measured reel-ins s_j (m) and tensions T_j (N), (2,).

    The wires' in-arm length changes are dP_j = -s_j + T_j l/(E A); their difference is
    -2 d sum sin(theta_i/2) (the h0 part is common to both). It is linearised about a nearby
    shape `theta_near_rad` (N,) (the model's): a change x of the difference moves the tip
    angle by x / (-d mean cos(theta/2)).
    """
    # One pass of scalar math over the joints: on an arm of ~10 joints it costs a fraction of
    # the complex exponential and three numpy reductions it replaces (this runs every cycle).
    angles = theta_near_rad.tolist()
    angle_sum = sin_sum = cos_sum = 0.0
    for angle in angles:
        angle_sum += angle
        sin_sum += math.sin(0.5 * angle)
        cos_sum += math.cos(0.5 * angle)
    return tip_angle_from_wire_sums(reel_in_m, tension_n, arm.base_angle_rad + angle_sum,
                                    complex(cos_sum, sin_sum), len(angles), arm)


def tip_angle_from_wire_sums(reel_in_m: FloatArray | tuple[float, float],
                             tension_n: FloatArray | tuple[float, float],
                             near_tip_angle_rad: float, half_sum: complex, joint_count: int,
                             arm: ArmConfig) -> float:
    """`tip_angle_from_wires` about a shape given by its tip angle a_N (rad) and half-angle
    phasor sum sum_i exp(i theta_i / 2) over its `joint_count` joints: what the tracking
    update's pose already holds (`tracking_step.ScalarPose.tip_angle_rad`, `.half_sum`), so
    the loop does not take the nine sines and cosines again."""
    measured_difference = float(reel_in_m[1] - reel_in_m[0]) \
        + float(tension_n[0] - tension_n[1]) * arm.wire_compliance_m_per_n
    near_difference = -2.0 * arm.wire_spacing_m * half_sum.imag
    slope = -arm.wire_spacing_m * half_sum.real / joint_count
    return near_tip_angle_rad + (measured_difference - near_difference) / slope


class TipAngleLoop:
    """Integral correction of the tip target from the estimated tip angle.

    bandwidth_hz well below the tension loop's (the cascade needs the inner loop settled);
    limit_rad bounds how far the model may be overruled.
    """

    def __init__(self, bandwidth_hz: float, limit_rad: float) -> None:
        self.gain_per_s = 2.0 * math.pi * bandwidth_hz
        self.limit_rad = limit_rad
        self.correction_rad = 0.0

    def reset(self) -> None:
        self.correction_rad = 0.0

    def update(self, target_rad: float, estimate_rad: float, dt: float,
               hold: bool = False) -> float:
        """The corrected target. `hold` freezes the integrator (invalid data, saturation)."""
        if not hold and math.isfinite(estimate_rad):
            self.correction_rad += self.gain_per_s * (target_rad - estimate_rad) * dt
            self.correction_rad = max(-self.limit_rad, min(self.limit_rad, self.correction_rad))
        return target_rad + self.correction_rad
