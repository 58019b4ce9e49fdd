"""What inverse statics is asked (`Target`) and what it answers (`InverseSolution`)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from controller.kinematics import FloatArray, TipPose
from controller.statics import Evaluation, Geometry
from controller.tracking_step import ScalarPose


class TargetKind(enum.StrEnum):
    """What a `Target` fixes. A str enum: its values are the names the command line and JSON
    use, and a kind compares equal to its name."""

    TIP_ANGLE = "tip_angle"
    TIP_X = "tip_x"
    TIP_Y = "tip_y"
    TIP_XY = "tip_xy"


TARGET_KINDS = tuple(kind.value for kind in TargetKind)


@dataclass(frozen=True)
class Target:
    """What the tip should do: `kind` a `TargetKind` (or its name, converted), value in rad or
    m (two values for tip_xy)."""

    kind: TargetKind
    value: tuple[float, ...]

    def __post_init__(self) -> None:
        value = self.value
        if self.kind is TargetKind.TIP_ANGLE and len(value) == 1 and math.isfinite(value[0]):
            return  # the control loop's target, once per cycle: the general checks below
        if self.kind not in TARGET_KINDS:
            raise ValueError(f"target kind must be one of {TARGET_KINDS}, got {self.kind!r}")
        object.__setattr__(self, "kind", TargetKind(self.kind))  # a name given as a str
        expected = 2 if self.kind is TargetKind.TIP_XY else 1
        if len(self.value) != expected or not all(math.isfinite(v) for v in self.value):
            raise ValueError(
                f"{self.kind} target needs {expected} finite value(s), got {self.value}"
            )

    @classmethod
    def tip_angle(cls, angle_rad: float) -> Target:
        value = float(angle_rad)
        if cls is not Target or not math.isfinite(value):
            return cls(TargetKind.TIP_ANGLE, (value,))  # the checks, and their error
        # The control loop's target, once per cycle: stored as `solution_of` stores a
        # solution (one `__dict__` instead of `__init__`'s two `object.__setattr__` and
        # `__post_init__`, whose checks a finite angle passes). The same frozen instance.
        target = _new_instance(Target)
        _store(target, "__dict__", {"kind": TargetKind.TIP_ANGLE, "value": (value,)})
        return target

    @classmethod
    def tip_x(cls, x_m: float) -> Target:
        return cls(TargetKind.TIP_X, (float(x_m),))

    @classmethod
    def tip_y(cls, y_m: float) -> Target:
        return cls(TargetKind.TIP_Y, (float(y_m),))

    @classmethod
    def tip_xy(cls, x_m: float, y_m: float) -> Target:
        return cls(TargetKind.TIP_XY, (float(x_m), float(y_m)))


@dataclass(frozen=True)
class InverseSolution:
    """Result of inverse statics.

    moment_nm: actuation moment M; tension_n (2,) T1, T2 in N; theta_rad (N,); stop_side (N,);
    tip: the tip pose reached; target_error: reached minus wanted (rad or m, (1,) or (2,));
    reachable: whether the target is met within tolerance; converged: whether the equilibrium
    and the target equations were met (False means a bounded update ran out of steps: the
    state is the stepped one, equilibrium_residual_nm was measured before that step and
    stop_side marks the joints the step put on a stop).
    """

    moment_nm: float
    tension_n: FloatArray
    theta_rad: FloatArray
    stop_side: np.ndarray
    tip: TipPose
    target_error: FloatArray
    reachable: bool
    converged: bool
    iterations: int
    equilibrium_residual_nm: float
    wire_length_change_m: FloatArray = field(repr=False)
    pulley_reel_in_m: FloatArray = field(repr=False)
    pulley_angle_rad: FloatArray = field(repr=False)
    # The trigonometry of theta_rad (read-only), so the next update need not recompute it.
    geometry: Geometry | ScalarPose | None = field(default=None, repr=False, compare=False)


_new_instance = object.__new__
_store = object.__setattr__


def solution_of(moment_nm: float, tension_n: FloatArray, theta_rad: FloatArray,
                stop_side: np.ndarray, tip: TipPose, target_error: FloatArray,
                reachable: bool, converged: bool, iterations: int,
                equilibrium_residual_nm: float, wire_length_change_m: FloatArray,
                pulley_reel_in_m: FloatArray, pulley_angle_rad: FloatArray,
                geometry: Geometry | ScalarPose | None) -> InverseSolution:
    """`InverseSolution(...)` with every field given, for the per-cycle update: the fields go
    into the new instance's `__dict__` in one step, where the generated `__init__` of a
    frozen dataclass stores them through one `object.__setattr__` call each (fourteen here,
    measured 3.8 µs against 0.9). The instance is the same: frozen, equal, replaceable."""
    solution = _new_instance(InverseSolution)
    _store(solution, "__dict__", {
        "moment_nm": moment_nm, "tension_n": tension_n, "theta_rad": theta_rad,
        "stop_side": stop_side, "tip": tip, "target_error": target_error,
        "reachable": reachable, "converged": converged, "iterations": iterations,
        "equilibrium_residual_nm": equilibrium_residual_nm,
        "wire_length_change_m": wire_length_change_m, "pulley_reel_in_m": pulley_reel_in_m,
        "pulley_angle_rad": pulley_angle_rad, "geometry": geometry})
    return solution


def target_error(target: Target, tip: TipPose) -> FloatArray:
    """Reached minus wanted for a tip pose, shape (1,) or (2,)."""
    if target.kind is TargetKind.TIP_ANGLE:
        return np.array([tip.angle_rad - target.value[0]])
    if target.kind is TargetKind.TIP_X:
        return np.array([tip.x_m - target.value[0]])
    if target.kind is TargetKind.TIP_Y:
        return np.array([tip.y_m - target.value[0]])
    return np.array([tip.x_m - target.value[0], tip.y_m - target.value[1]])


def target_error_jacobian(target: Target, evaluation: Evaluation,
                          ones: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(reached - wanted, shape (m,); d error / d theta, shape (m, N)) at `evaluation`;
    `ones` is the tip angle's Jacobian, a (1, N) row of ones kept by the caller."""
    if target.kind is TargetKind.TIP_ANGLE:
        error = np.array([evaluation.tip_angle_rad - target.value[0]])
        return error, ones
    tip = evaluation.tip
    # d p_N / d theta_i = 1j * (p_N - p_{i-1}) as complex numbers.
    dx, dy = -evaluation.tip_lever.imag, evaluation.tip_lever.real
    if target.kind is TargetKind.TIP_X:
        return np.array([tip.real - target.value[0]]), dx[None, :]
    if target.kind is TargetKind.TIP_Y:
        return np.array([tip.imag - target.value[0]]), dy[None, :]
    error = np.array([tip.real - target.value[0], tip.imag - target.value[1]])
    return error, np.vstack([dx, dy])
