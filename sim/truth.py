"""The plant's truth: an in-process snapshot, and its debug frames in the truth ID range.

`drivers.wirearm_codec` has TruthTipAngle (truth_base) and TruthTipPosition (truth_base + 1).
The shape and the arm-side tensions need two more frames, defined here with the codec's conventions
(`drivers.layout.Layout`, little-endian signals, `pack`/`unpack`): TruthJoints (truth_base + 2,
multiplexed by joint pair) and TruthTension (truth_base + 3). Truth frames are unprotected:
only tests and plots read them, never the controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from controller.kinematics import FloatArray, TipPose
from controller.statics import TipLoad
from drivers.layout import Layout, Signal, unpack
from drivers.wirearm_codec import (
    TruthTipAngle,
    TruthTipPosition,
    encode_truth_tip_angle,
    encode_truth_tip_position,
)

TRUTH_JOINTS_OFFSET = 2
TRUTH_TENSION_OFFSET = 3

TRUTH_JOINTS = Layout("TruthJoints", 7, (
    Signal("pair", 0, 8),
    Signal("theta_a_rad", 8, 24, signed=True, scale=1e-6, unit="rad"),
    Signal("theta_b_rad", 32, 24, signed=True, scale=1e-6, unit="rad"),
), protected=False, doc="simulated plant only: joints 2*pair and 2*pair + 1")

TRUTH_TENSION = Layout("TruthTension", 8, (
    Signal("arm_tension1_n", 0, 32, signed=True, scale=1e-5, unit="N"),
    Signal("arm_tension2_n", 32, 32, signed=True, scale=1e-5, unit="N"),
), protected=False, doc="simulated plant only: tension the arm feels (after routing friction)")


@dataclass(frozen=True)
class Truth:
    """What the simulated arm really does at `time_s` (after step number `step`).

    theta_rad (N,); tip pose; arm_tension_n (2,) what the arm feels; cell_tension_n (2,) the
    noise-free tension at the load cells; reel_in_m (2,) pulley reel-in s_j; pulley_rad (2,)
    true pulley angles; friction_ratio (2,) T_arm / T_cell; load the tip load. The arrays are
    read-only: snapshots share them with the plant's solved state instead of copying.
    """

    time_s: float
    step: int
    theta_rad: FloatArray
    tip: TipPose
    arm_tension_n: FloatArray
    cell_tension_n: FloatArray
    reel_in_m: FloatArray
    pulley_rad: FloatArray
    friction_ratio: FloatArray
    load: TipLoad
    solver_iterations: int
    converged: bool


def truth_frames(truth_base: int, truth: Truth) -> list[can.Message]:
    """Every truth frame for one snapshot: tip angle, tip position, joints, tensions."""
    frames = [
        encode_truth_tip_angle(truth_base, TruthTipAngle(truth.tip.angle_rad,
                                                         truth.step % (1 << 32))),
        encode_truth_tip_position(truth_base + 1, TruthTipPosition(truth.tip.x_m,
                                                                   truth.tip.y_m)),
    ]
    theta = truth.theta_rad.tolist()
    if len(theta) % 2:
        theta.append(0.0)
    joints_id = truth_base + TRUTH_JOINTS_OFFSET
    joints = TRUTH_JOINTS.compiled
    for pair in range(len(theta) // 2):
        frames.append(_message(joints_id, joints.pack(
            joints_id, (pair, theta[2 * pair], theta[2 * pair + 1]))))
    tension_id = truth_base + TRUTH_TENSION_OFFSET
    frames.append(_message(tension_id, TRUTH_TENSION.compiled.pack(
        tension_id, truth.arm_tension_n.tolist())))
    return frames


def decode_truth_joints(msg: can.Message) -> tuple[int, float, float]:
    """(pair, theta_{2 pair}, theta_{2 pair + 1}) in rad."""
    values = unpack(TRUTH_JOINTS, msg.arbitration_id, bytes(msg.data))
    return int(values["pair"]), values["theta_a_rad"], values["theta_b_rad"]


def decode_truth_tension(msg: can.Message) -> tuple[float, float]:
    """Arm-side tensions (T1, T2) in N."""
    values = unpack(TRUTH_TENSION, msg.arbitration_id, bytes(msg.data))
    return values["arm_tension1_n"], values["arm_tension2_n"]


def _message(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)
