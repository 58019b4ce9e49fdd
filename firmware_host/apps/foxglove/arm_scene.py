"""The arm's shape as a Foxglove 3D scene: the backbone through the joint pins, the vertebrae as
boxes, the two wires through their holes and the tip frame.

Geometry (`arm_geometry`) is numpy on the model's conventions (shared/model-notes.md: origin
at joint 1, x along the resting arm, y up, the arm in the z = 0 plane); `scene_update` and
`tip_transform` turn it into foxglove-sdk messages (the optional `foxglove` extra).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from controller.config import ArmConfig
from controller.kinematics import FloatArray, joint_positions_m, link_angles_rad

if TYPE_CHECKING:
    from foxglove.messages import FrameTransform, SceneUpdate

BASE_FRAME = "arm_base"
TIP_FRAME = "arm_tip"
ENTITY_ID = "arm"
# Vertebra boxes: as wide as the wire spacing plus a rim, as deep as they are wide.
RIM_M = 0.002


@dataclass(frozen=True)
class ArmGeometry:
    """Joint pins (N+1, 2) m; link angles (N,) rad; vertebra centres (N+1, 2) m (index 0 is the
    base vertebra behind joint 1); wire hole paths (2, 2N+2, 2) m, wire 1 the upper."""

    pins_m: FloatArray
    link_angle_rad: FloatArray
    vertebra_centre_m: FloatArray
    vertebra_angle_rad: FloatArray
    wire_path_m: FloatArray


def arm_geometry(theta_rad: FloatArray, arm: ArmConfig) -> ArmGeometry:
    """Where everything is for joint angles theta_rad (N,) rad."""
    pins = joint_positions_m(theta_rad, arm.link_length_m, arm.base_angle_rad)
    alpha = link_angles_rad(theta_rad, arm.base_angle_rad)
    # Vertebra 0 is the base, ending h0/2 behind joint 1; vertebra i rides on link i, its faces
    # h0/2 after pin i-1 and h0/2 before pin i (the pins sit mid-gap).
    angles = np.concatenate(([arm.base_angle_rad], alpha))
    starts = np.vstack((pins[:1], pins[:-1]))
    direction = np.column_stack((np.cos(angles), np.sin(angles)))
    normal = np.column_stack((-np.sin(angles), np.cos(angles)))
    half_gap, length = 0.5 * arm.joint_gap_m, arm.vertebra_length_m
    near = starts + half_gap * direction
    near[0] = pins[0] - (half_gap + length) * direction[0]
    far = near + length * direction
    centres = 0.5 * (near + far)
    faces = np.stack((near, far), axis=1).reshape(-1, 2)  # (2N+2, 2): each vertebra's faces
    face_normal = np.repeat(normal, 2, axis=0)
    half = 0.5 * arm.wire_spacing_m
    wires = np.stack((faces + half * face_normal, faces - half * face_normal))
    return ArmGeometry(pins, alpha, centres, angles, wires)


def _quaternion_z(angle_rad: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(0.5 * angle_rad), math.cos(0.5 * angle_rad)


def scene_update(theta_rad: FloatArray, arm: ArmConfig, time_ns: int) -> SceneUpdate:
    """One `foxglove.SceneUpdate` with the arm entity (replaces the previous one: same id)."""
    from foxglove.messages import (
        Color,
        CubePrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Timestamp,
        Vector3,
    )

    geometry = arm_geometry(theta_rad, arm)

    def points(xy: FloatArray) -> list[Point3]:
        return [Point3(x=float(x), y=float(y), z=0.0) for x, y in xy]

    identity = Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
    backbone = LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=identity,
                             thickness=0.0015, points=points(geometry.pins_m),
                             color=Color(r=0.1, g=0.1, b=0.1, a=1.0))
    wire_colors = (Color(r=0.12, g=0.47, b=0.71, a=1.0), Color(r=1.0, g=0.5, b=0.05, a=1.0))
    wires = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=identity,
                           thickness=0.0005, points=points(path), color=color)
             for path, color in zip(geometry.wire_path_m, wire_colors, strict=True)]
    width = arm.wire_spacing_m + 2.0 * RIM_M
    size = Vector3(x=arm.vertebra_length_m, y=width, z=width)
    grey = Color(r=0.75, g=0.75, b=0.78, a=0.6)
    cubes = []
    for (x, y), angle in zip(geometry.vertebra_centre_m, geometry.vertebra_angle_rad,
                             strict=True):
        qx, qy, qz, qw = _quaternion_z(float(angle))
        pose = Pose(position=Vector3(x=float(x), y=float(y), z=0.0),
                    orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))
        cubes.append(CubePrimitive(pose=pose, size=size, color=grey))
    stamp = Timestamp(time_ns // 1_000_000_000, time_ns % 1_000_000_000)
    entity = SceneEntity(timestamp=stamp, frame_id=BASE_FRAME, id=ENTITY_ID,
                         lines=[backbone, *wires], cubes=cubes)
    return SceneUpdate(entities=[entity])


def tip_transform(theta_rad: FloatArray, arm: ArmConfig, time_ns: int) -> FrameTransform:
    """The tip frame (x along the last link) in the base frame."""
    from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3

    geometry = arm_geometry(theta_rad, arm)
    x, y = geometry.pins_m[-1]
    qx, qy, qz, qw = _quaternion_z(float(geometry.link_angle_rad[-1]))
    return FrameTransform(timestamp=Timestamp(time_ns // 1_000_000_000, time_ns % 1_000_000_000),
                          parent_frame_id=BASE_FRAME, child_frame_id=TIP_FRAME,
                          translation=Vector3(x=float(x), y=float(y), z=0.0),
                          rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))
