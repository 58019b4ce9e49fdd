"""The wire-kinematic tip estimate from a tracking pose's own sums (tip angle, half-angle
phasor sum), as the control law takes it from the per-cycle solution's pose, is the estimate
from the pose's joint angles."""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.kinematics import pulley_reel_in_m, wire_length_change_m
from controller.statics import StaticsModel
from controller.tip_observer import tip_angle_from_wire_sums, tip_angle_from_wires
from controller.tracking_step import TrackingKernel


@pytest.mark.parametrize("offset_m", [0.0, 2e-4, -5e-4])
def test_estimate_from_the_pose_sums_is_the_estimate_from_the_angles(arm: ArmConfig,
                                                                      offset_m: float) -> None:
    theta = np.linspace(-0.15, 0.25, arm.link_count)
    theta.flags.writeable = False
    pose = TrackingKernel(StaticsModel(arm)).pose(theta)
    tension = (4.0, 2.5)
    reel_in = pulley_reel_in_m(wire_length_change_m(theta, arm), np.array(tension), arm)
    measured = (float(reel_in[0]) + offset_m, float(reel_in[1]))  # a shape off the model's
    from_angles = tip_angle_from_wires(measured, tension, theta, arm)
    from_sums = tip_angle_from_wire_sums(measured, tension, pose.tip_angle_rad, pose.half_sum,
                                         len(pose.angles), arm)
    assert from_sums == pytest.approx(from_angles, abs=1e-13)
    if offset_m == 0.0:  # the exact shape: the estimate is its tip angle
        assert from_sums == pytest.approx(arm.base_angle_rad + float(theta.sum()), abs=1e-12)
    else:
        assert abs(from_sums - pose.tip_angle_rad) > 1e-4  # the offset moves the estimate
