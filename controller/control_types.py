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
