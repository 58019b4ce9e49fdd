"""The scene's geometry agrees with the model's kinematics: pins, vertebrae, wire chords."""

from __future__ import annotations

import numpy as np

from controller.config import load_arm_config
from controller.config.paths import shipped_root
from controller.kinematics import joint_positions_m, wire_chord_lengths_m
from firmware_host.apps.foxglove.arm_scene import arm_geometry

ARM = load_arm_config(shipped_root() / "configs" / "arm.yaml")


def test_the_wires_cross_each_gap_along_the_models_chords() -> None:
    rng = np.random.default_rng(7)
    for _ in range(5):
        theta = rng.uniform(-ARM.joint_stop_rad, ARM.joint_stop_rad, ARM.link_count)
        geometry = arm_geometry(theta, ARM)
        np.testing.assert_allclose(geometry.pins_m, joint_positions_m(
            theta, ARM.link_length_m, ARM.base_angle_rad), atol=1e-15)
        for wire, offset in ((0, 0.5 * ARM.wire_spacing_m), (1, -0.5 * ARM.wire_spacing_m)):
            path = geometry.wire_path_m[wire]
            # Faces alternate near, far per vertebra: gap i runs from far face i-1 to near face i.
            gaps = np.linalg.norm(path[2::2] - path[1:-1:2], axis=1)
            np.testing.assert_allclose(gaps, wire_chord_lengths_m(theta, offset,
                                                                  ARM.joint_gap_m), atol=1e-12)
            inside = np.linalg.norm(path[1::2] - path[0::2], axis=1)
            np.testing.assert_allclose(inside, ARM.vertebra_length_m, atol=1e-12)
        # Each vertebra centre lies mid-link, half a link before its far pin.
        mid = 0.5 * (geometry.pins_m[:-1] + geometry.pins_m[1:])
        np.testing.assert_allclose(geometry.vertebra_centre_m[1:], mid, atol=1e-12)
