"""Statics model of the wire-driven arm and the pure control law (no I/O, no clock)."""

from controller.config import ArmConfig, ConfigError, load_arm_config
from controller.errors import ControllerError, ConvergenceError
from controller.forward import ForwardSolution, forward_statics
from controller.inverse import InverseSolution, InverseStatics, Target
from controller.kinematics import (
    TipPose,
    constant_curvature_guess,
    constant_curvature_tip,
    joint_positions_m,
    link_angles_rad,
    pulley_angle_rad,
    pulley_reel_in_m,
    tip_pose,
    wire_chord_lengths_m,
    wire_length_change_m,
)
from controller.statics import NO_LOAD, StaticsModel, TipLoad

__all__ = [
    "NO_LOAD",
    "ArmConfig",
    "ConfigError",
    "ControllerError",
    "ConvergenceError",
    "ForwardSolution",
    "InverseSolution",
    "InverseStatics",
    "StaticsModel",
    "Target",
    "TipLoad",
    "TipPose",
    "constant_curvature_guess",
    "constant_curvature_tip",
    "forward_statics",
    "joint_positions_m",
    "link_angles_rad",
    "load_arm_config",
    "pulley_angle_rad",
    "pulley_reel_in_m",
    "tip_pose",
    "wire_chord_lengths_m",
    "wire_length_change_m",
]
