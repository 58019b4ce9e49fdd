"""Calibration acceptance: recovered vs true parameters on the shipped plant and variants.

    python -m benchmarks.bench_calibration [--sampled N]

For each plant truth (configs/sim.yaml and members of sim/variants.py, with no tip weight:
the arm is calibrated unloaded) runs the lock-step experiments and the fit exactly as
`wirearm calibrate --lockstep` does and prints a table: true value, fitted value, error in
percent and in units of the fit's own std. Truth is used for scoring only.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

from controller.calibration.fit import fit_statics
from controller.config import load_arm_config
from controller.config.paths import shipped_root
from controller.control_config import load_control_config
from controller.experiment import ExperimentPlan
from drivers import load_bus_config
from firmware_host.apps.calibrate import experiment_points, run_lockstep, with_auto_run
from sim.config import SimConfig, load_sim_config
from sim.equilibrium import wire_stiffness_n_per_m
from sim.variants import FAMILY, PlantVariant, apply_variant, sampled_family

CONFIGS = shipped_root() / "configs"


def truth_values(sim: SimConfig) -> dict[str, float]:
    wrap = sim.friction.wrap_angle_rad[0]
    return {
        "joint_stiffness_nm_per_rad": sim.arm.joint_stiffness,
        "wire_spacing_m": sim.arm.wire_spacing_m,
        "vertebra_mass_kg": sim.arm.vertebra_mass_kg,
        "wire_compliance_m_per_n": 1.0 / wire_stiffness_n_per_m(
            sim.arm, sim.wires.series_compliance_m_per_n),
        "routing_friction_exponent": (sim.friction.coefficient * wrap
                                      if sim.friction.enabled else 0.0),
        "loadcell_offset_difference_n": sim.load_cells.offset_n[0] - sim.load_cells.offset_n[1],
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sampled", type=int, default=1, help="sampled plants to add")
    args = parser.parse_args()
    arm = load_arm_config(CONFIGS / "arm.yaml")
    control = with_auto_run(load_control_config(CONFIGS / "control.yaml"))
    bus = load_bus_config(CONFIGS / "bus.yaml")
    base = load_sim_config(CONFIGS / "sim.yaml")
    plants: list[tuple[str, SimConfig]] = [("configs/sim.yaml", base)]
    chosen = [v for v in FAMILY if v.name in ("stiff-heavy-sticky", "soft-light-slick")]
    chosen += list(sampled_family(args.sampled, seed=7))
    for variant in chosen:
        unloaded: PlantVariant = dataclasses.replace(variant, tip_mass_kg=0.0)
        plants.append((variant.name, apply_variant(base, arm, unloaded)))
    print(f"{'plant':22s} {'parameter':30s} {'true':>11s} {'fitted':>11s} {'err %':>7s} "
          f"{'err/std':>7s}")
    for name, sim in plants:
        started = time.perf_counter()
        run = run_lockstep(arm, control, bus, sim, ExperimentPlan())
        experiments_s = time.perf_counter() - started
        points = experiment_points(run, arm.pulley_radius_m)
        fit = fit_statics(arm, points,
                          compliance_start_m_per_n=run.measured_compliance_m_per_n)
        fit_s = time.perf_counter() - started - experiments_s
        for parameter, true in truth_values(sim).items():
            value = fit.values[parameter]
            error = value.value - true
            percent = 100.0 * error / true if true else math.nan
            print(f"{name:22s} {parameter:30s} {true:11.5g} {value.value:11.5g} {percent:7.2f} "
                  f"{error / value.std if value.std else math.nan:7.1f}")
        print(f"{name:22s} chi2 {fit.chi2_reduced:.2f}, residual {1e6 * fit.residual_rms_m:.1f} "
              f"um, simulated {run.simulated_s:.1f} s, experiments {experiments_s:.1f} s + fit "
              f"{fit_s:.1f} s wall, zero pose read {run.zero_pose_tip_angle_rad:.4f} rad")


if __name__ == "__main__":
    main()
