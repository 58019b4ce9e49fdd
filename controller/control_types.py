"""What the control law is asked (`Mode`, `ControlInput`) and what it answers (`ControlOutput`).

`controller.control_law` re-exports them; the law itself is there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class Mode(Enum):
    """What the executive asks of the control law this cycle."""

    HOLD = "hold"                        # keep the last command, no feedback
    PRETENSION = "pretension"            # tension control to Tp from wherever the pulleys are
    TRACK = "track"                      # feedforward + feedback toward the tip target
    RETURN_TO_ZERO = "return_to_zero"    # safe action: pulleys back to the pretension zero
    EXPERIMENT = "experiment"            # identification: pulleys follow an ExperimentProgram


@dataclass(frozen=True)
class ControlInput:
    """One cycle's measurements and request. Angles in rad, tensions in N."""

    mode: Mode
    target_tip_angle_rad: float
    tension_n: tuple[float, float]
    tension_valid: bool
    pulley_angle_rad: tuple[float, float]


@dataclass(frozen=True)
class ControlOutput:
    """One cycle's commands and what produced them."""

    pulley_command_rad: tuple[float, float]
    pulley_velocity_rad_s: tuple[float, float]
    desired_tension_n: tuple[float, float]
    feedforward_rad: tuple[float, float]
    correction_rad: tuple[float, float]
    target_tip_angle_rad: float
    model_tip_angle_rad: float
    reachable: bool
    rate_limited: bool
    # The tip angle the wire kinematics read from the measured pulleys and tensions (rad), the
    # outer loop's feedback; NaN outside tracking or with the tip loop off.
    estimated_tip_angle_rad: float = math.nan


Pair = tuple[float, float]


_new_instance = object.__new__
_store = object.__setattr__


def input_of(mode: Mode, target_tip_angle_rad: float, tension_n: tuple[float, float],
             tension_valid: bool, pulley_angle_rad: tuple[float, float]) -> ControlInput:
    """`ControlInput(...)` with its fields stored in one step: one is built every cycle, and a
    frozen dataclass's `__init__` pays one `object.__setattr__` per field (1.3 µs against 0.5
    here). The instance is the same: frozen, equal, replaceable."""
    inputs = _new_instance(ControlInput)
    _store(inputs, "__dict__", {
        "mode": mode, "target_tip_angle_rad": target_tip_angle_rad, "tension_n": tension_n,
        "tension_valid": tension_valid, "pulley_angle_rad": pulley_angle_rad})
    return inputs


def output_of(pulley_command_rad: Pair, pulley_velocity_rad_s: Pair, desired_tension_n: Pair,
              feedforward_rad: Pair, correction_rad: Pair, target_tip_angle_rad: float,
              model_tip_angle_rad: float, reachable: bool, rate_limited: bool,
              estimated_tip_angle_rad: float = math.nan) -> ControlOutput:
    """`ControlOutput(...)` with its fields stored in one step (2.1 µs against 0.7 here, once
    per cycle); the same frozen instance. Every field is given: tests check the two agree."""
    output = _new_instance(ControlOutput)
    _store(output, "__dict__", {
        "pulley_command_rad": pulley_command_rad,
        "pulley_velocity_rad_s": pulley_velocity_rad_s,
        "desired_tension_n": desired_tension_n, "feedforward_rad": feedforward_rad,
        "correction_rad": correction_rad, "target_tip_angle_rad": target_tip_angle_rad,
        "model_tip_angle_rad": model_tip_angle_rad, "reachable": reachable,
        "rate_limited": rate_limited, "estimated_tip_angle_rad": estimated_tip_angle_rad})
    return output
