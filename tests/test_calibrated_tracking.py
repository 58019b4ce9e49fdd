"""Configs from `wirearm calibrate --lockstep` make the tip track better on a plant far from
the model (benchmarks.bench_tracking --calibrated is the family-wide table)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.bench_tracking import CALIBRATED_TIP_RMS, measure
from benchmarks.tracking_calibration import calibrate_plant
from controller.config.paths import default_config_path
from controller.control_config import load_control_config
from sim.variants import variant_by_name

pytestmark = pytest.mark.slow  # a calibration and two 14 s lock-step runs (~25 s)


def test_calibrated_configs_track_the_tip_within_the_issue_target(tmp_path: Path) -> None:
    # k x1.08, d x0.95, m x1.10, mu 0.08, compliance x2, 15 g hung at 3 s: the family's
    # stickiest corner, where the zero pose read in the experiments' start-up was 2 deg off
    # the calibrated start-up's (firmware_host.apps.calibrate.zero_pose_after_startup).
    variant = variant_by_name("stiff-heavy-sticky")
    calibration = calibrate_plant(variant, tmp_path)
    shipped = measure(variant, "jogs", "uncal",
                      load_control_config(default_config_path("control.yaml")))
    calibrated = measure(variant, "jogs", "cal", calibration.control, calibration.arm)
    assert calibrated.final_state == "RUN"
    assert calibrated.estimate_rms < 0.005  # the wire estimate: calibrated d, c and zero pose
    assert calibrated.tip_rms <= CALIBRATED_TIP_RMS
    assert calibrated.tip_rms < 0.5 * shipped.tip_rms
