"""Calibrated configs for `benchmarks.bench_tracking --calibrated`, made as a user makes them.

For one plant of the family: the plant unloaded (calibration is done with nothing on the tip),
the identification experiments through the executive on one simulated clock, the fit, the
acceptance checks, the rendered and re-read `arm.yaml` / `control.yaml` written to a directory
and loaded back by the project's loaders: exactly the steps of `wirearm calibrate --lockstep
--out DIR` (firmware_host/commands/calibrate.py), so a change there is measured here.

The zero pose is the one external measurement: the command's simulated protractor reads the
plant's tip angle at the pulley zero with 0.25 deg of seeded noise (PROTRACTOR_STD_RAD); a
protractor read to the nearest `PROTRACTOR_RESOLUTION_DEG` is then rounded to it, as a person
reading a 0.5 deg scale would type it in (`--zero-pose-deg`). Truth enters only there (the
instrument's reading) and, in the benchmark, in the scoring.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

from controller.calibration.fit import fit_statics
from controller.calibration.result import calibrated_configs, check_fit
from controller.config import ArmConfig, load_arm_config
from controller.config.paths import default_config_path
from controller.control_config import ControlConfig, load_control_config
from controller.experiment import ExperimentPlan
from drivers import load_bus_config
from firmware_host.apps import calibration_output as output
from firmware_host.apps.calibrate import (
    PROTRACTOR_STD_RAD,
    experiment_points,
    run_lockstep,
    with_auto_run,
    zero_pose_after_startup,
)
from sim.config import load_sim_config
from sim.variants import PlantVariant, apply_variant

PROTRACTOR_RESOLUTION_DEG = 0.5


@dataclass(frozen=True)
class PlantCalibration:
    """What `wirearm calibrate` wrote for one plant, loaded back, and how long it took."""

    arm: ArmConfig
    control: ControlConfig
    zero_pose_read_rad: float      # the protractor's reading as typed in (rounded)
    zero_pose_instrument_rad: float  # the simulated protractor before rounding
    friction_exponent: float       # the fitted mu * phi
    wall_s: float

    def describe(self) -> str:
        return (f"k {self.arm.joint_stiffness_nm_per_rad:.5g} N*m/rad, "
                f"d {1e3 * self.arm.wire_spacing_m:.4f} mm, "
                f"m {1e3 * self.arm.vertebra_mass_kg:.4f} g, "
                f"c {self.arm.wire_compliance_m_per_n:.4g} m/N, mu*phi "
                f"{self.friction_exponent:.4f}, zero pose read "
                f"{math.degrees(self.zero_pose_read_rad):.1f} deg (instrument "
                f"{math.degrees(self.zero_pose_instrument_rad):.2f}), {self.wall_s:.0f} s")


def protractor_reading(angle_rad: float) -> float:
    """`angle_rad` as read off a protractor's PROTRACTOR_RESOLUTION_DEG scale (rad)."""
    step = PROTRACTOR_RESOLUTION_DEG
    return math.radians(step * round(math.degrees(angle_rad) / step))


def calibrate_plant(variant: PlantVariant, out_dir: Path,
                    zero_from_experiments: bool = False) -> PlantCalibration:
    """Calibrate `variant` (unloaded) into `out_dir` and load the written configs back.
    `zero_from_experiments`: keep the protractor reading of the experiments' own start-up
    (input configs) instead of reading it after a start-up with the calibrated ones."""
    start = time.perf_counter()
    model = load_arm_config(default_config_path("arm.yaml"))
    control = load_control_config(default_config_path("control.yaml"))
    bus = load_bus_config(default_config_path("bus.yaml"))
    unloaded = dataclasses.replace(variant, tip_mass_kg=0.0)
    sim = apply_variant(load_sim_config(default_config_path("sim.yaml")), model, unloaded)
    run = run_lockstep(model, with_auto_run(control), bus, sim, ExperimentPlan())
    points = experiment_points(run, model.pulley_radius_m)
    fit = fit_statics(model, points, compliance_start_m_per_n=run.measured_compliance_m_per_n)
    check_fit(fit)  # a refused fit raises: the benchmark reports it, it does not paper over it
    instrument = run.zero_pose_tip_angle_rad  # the simulated protractor: truth + 0.25 deg noise
    assert instrument is not None
    calibrated = calibrated_configs(model, control, fit, instrument, PROTRACTOR_STD_RAD)
    if not zero_from_experiments:  # as the command: read again after a calibrated start-up
        instrument = zero_pose_after_startup(calibrated.arm, calibrated.control, bus, sim)
    reading = protractor_reading(instrument)
    calibrated = calibrated_configs(model, control, fit, reading, PROTRACTOR_STD_RAD)
    texts = output.render(calibrated, "configs/arm.yaml, configs/control.yaml",
                          f"the equal and differential sweeps on {variant.name} (lock-step)")
    output.write(out_dir, texts, {"parameters": calibrated.parameters}, None, [])
    return PlantCalibration(load_arm_config(out_dir / "arm.yaml"),
                            load_control_config(out_dir / "control.yaml"), reading,
                            instrument, fit.value("routing_friction_exponent"),
                            time.perf_counter() - start)
