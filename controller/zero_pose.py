"""The arm's shape at the pulley zero, anchored where pretension first made both wires taut.

At the end of pretension the statics alone (the model's equilibrium at the tensions the arm
feels) mistake two things for the zero pose:
- a tip weight hung during pretension: it bends the arm down at equal tensions, and an
  unloaded model at those tensions cannot see it (the plant "stiff-wide-rigid" of the bench
  family hangs 20 g at 1.0 s, before the zero at 1.6 s: its tip then stood 0.59 rad below
  where the law believed, for the whole run);
- the routing friction at the pretension: the cells read 2 N, the arm feels 2 N times a
  capstan ratio the law only estimates (mu 0.03-0.08 over the family against the configured
  0.04: 0.02-0.04 rad of zero-pose bias).

The wire kinematics see both. From the moment both wires are taut (the engagement, at a
quarter of the pretension or less), the two wires' path difference changes by exactly
    dM = r_p (phi_2 - phi_1) + (T_1 - T_2) c_w        (pulley angles phi, tensions T)
whatever the loads. So the zero pose is the engagement pose (the statics at the low
engagement tensions, where the friction's share in newtons is a few times smaller) moved by
what the wires measured since. The shape carrying it is the model's equilibrium at the zero's
tensions with the vertical tip force F that gives that path difference: F is what the
tip-load observer then starts from (a weight hung during the ramp is known at the zero).
The engagement pose assumes no weight yet: a weight hung before both wires were taut is
counted only by what the ramp's tension change reveals of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.control_types import Pair
from controller.errors import ConvergenceError
from controller.forward import forward_statics
from controller.kinematics import FloatArray
from controller.statics import StaticsModel, TipLoad

PATH_TOLERANCE_M = 1e-8  # ~1 urad of tip angle on the 10 mm spacing
SECANT_ITERATIONS = 8
FIRST_FORCE_STEP_N = 0.01


@dataclass(frozen=True)
class WireSnapshot:
    """Pulley angles (rad), cell tensions and the arm tensions the law estimated from them
    (N) of one cycle, each (2,) as a pair."""

    pulley_angle_rad: Pair
    cell_tension_n: Pair
    arm_tension_n: Pair

    def path_difference_m(self, pulley_radius_m: float, wire_compliance_m_per_n: float) -> float:
        """The wires' path difference up to a constant (m): reel-in 2 - reel-in 1 plus the
        stretch difference."""
        (phi1, phi2), (tension1, tension2) = self.pulley_angle_rad, self.cell_tension_n
        return pulley_radius_m * (phi2 - phi1) + (tension1 - tension2) * wire_compliance_m_per_n


def path_difference_m(theta_rad: FloatArray, spacing_m: float) -> float:
    """-2 d sum sin(theta_i / 2): the wires' in-arm path difference of a shape (m)."""
    return -2.0 * spacing_m * sum(math.sin(0.5 * angle) for angle in theta_rad.tolist())


@dataclass(frozen=True)
class AnchoredZero:
    """The zero pose's shape (N,) rad and the vertical tip force (N) that holds it there."""

    theta_rad: FloatArray
    force_n: float


def anchored_zero(model: StaticsModel, known: TipLoad, engaged: WireSnapshot,
                  zero: WireSnapshot, measured_change_m: float, theta_start_rad: FloatArray,
                  force_limit_n: float) -> AnchoredZero | None:
    """The shape at the zero: the model's equilibrium at the zero's arm tensions whose path
    difference is the engagement pose's (the statics at the engagement's arm tensions and
    the known load) plus `measured_change_m`, found by a secant on the extra vertical tip
    force F (|F| <= the limit). None when the statics do not converge (the caller keeps its
    own zero)."""
    spacing = model.arm.wire_spacing_m
    try:
        engaged_theta = forward_statics(model, engaged.arm_tension_n, known,
                                        theta_start_rad).theta_rad
        wanted_m = path_difference_m(engaged_theta, spacing) + measured_change_m

        def miss(force_n: float) -> tuple[float, FloatArray]:
            load = TipLoad(known.fex_n, known.fey_n + force_n, known.me_nm)
            theta = forward_statics(model, zero.arm_tension_n, load,
                                    theta_start_rad).theta_rad
            return path_difference_m(theta, spacing) - wanted_m, theta

        previous_force, (previous_error, theta) = 0.0, miss(0.0)
        force, solved_force = FIRST_FORCE_STEP_N, 0.0
        for _ in range(SECANT_ITERATIONS):
            if abs(previous_error) < PATH_TOLERANCE_M:
                break
            error, theta = miss(force)
            solved_force = force
            if error == previous_error:
                break
            step = -error * (force - previous_force) / (error - previous_error)
            previous_force, previous_error = force, error
            force = max(-force_limit_n, min(force_limit_n, force + step))
    except ConvergenceError:
        return None
    return AnchoredZero(theta, solved_force)
