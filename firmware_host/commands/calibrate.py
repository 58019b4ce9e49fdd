"""`wirearm calibrate`: identify the arm from its own sensors and write calibrated configs.

    wirearm calibrate --lockstep [--sim-config Y] [--out DIR] [--json]
    wirearm calibrate --bus socketcan --channel can0 --zero-pose-deg A [--out DIR] [--json]
    wirearm calibrate --from-shapes FILE.csv [--out DIR] [--json]

`--json` prints one object (a public contract, docs/calibration.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from controller.calibration.fit import StaticsFit, fit_statics
from controller.calibration.points import FitPoints
from controller.calibration.result import (
    Calibrated,
    FitRefusedError,
    calibrated_configs,
    check_fit,
)
from controller.config.paths import default_config_path
from controller.experiment import ExperimentPlan, ProgramStatus
from firmware_host.apps import calibration_output as output
from firmware_host.apps.calibrate import (
    PROTRACTOR_STD_RAD,
    CalibrationAbortedError,
    ExperimentRun,
    experiment_points,
    make_program,
    run_lockstep,
    run_on_bus,
    with_auto_run,
    zero_pose_after_startup,
)
from firmware_host.commands.common import (
    LoopConfigs,
    add_bus_arguments,
    add_config_arguments,
    add_config_option,
    load_loop_configs,
)
from firmware_host.errors import UserError

JSON_HELP = """\
--json prints one object: parameters {name: {value, unit, std}}, residual_rms (m, after the
fit; residual_rms_before: with the input config), experiments {name: {points, duration_s}},
final_state (the executive's state at the end), out_dir (null when nothing was written),
written (bool), refused (null, or why nothing was written), identifiability, wall_s,
simulated_s (lock-step). Exit status: 0 written, 1 aborted (fault, e-stop, time-out),
3 fit refused, 130 interrupted."""


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="identify the arm (compliance, friction, stiffness, spacing, mass, "
        "zero pose) and write calibrated configs",
        description="Run identification experiments through the executive (same state "
        "machine, watchdogs and limits as `wirearm run`), fit the statics model to what the "
        "load cells and encoders saw and write arm.yaml, control.yaml, calibration.json and "
        "calibration.png into --out.", epilog=JSON_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--lockstep", action="store_true",
                       help="against the simulated plant on one simulated clock (deterministic)")
    where.add_argument("--from-shapes", type=Path, metavar="CSV",
                       help="offline: fit k, d, m and the base angle to measured shapes")
    add_config_option(parser, "sim")  # with --lockstep: the plant's truth
    add_bus_arguments(parser, default_interface=None)
    parser.add_argument("--zero-pose-deg", type=float, metavar="A",
                        help="the tip angle measured (camera, protractor) at the end of "
                        "pretension, degrees; with --lockstep a simulated protractor reads it "
                        "when not given")
    parser.add_argument("--zero-pose-std-deg", type=float, default=math.degrees(
        PROTRACTOR_STD_RAD), metavar="S", help="its uncertainty (default 0.25 deg)")
    parser.add_argument("--no-protractor", action="store_true",
                        help="with --lockstep: no simulated zero-pose measurement (zero pose "
                        "not calibrated)")
    parser.add_argument("--fit", metavar="NAMES",
                        help="with --from-shapes: comma-separated parameters to fit (default "
                        "joint_stiffness_nm_per_rad,wire_spacing_m,vertebra_mass_kg,"
                        "base_angle_rad)")
    parser.add_argument("--no-stops", action="store_true",
                        help="with --from-shapes: ignore the joint stops (as the paper's "
                        "simulation did)")
    parser.add_argument("--timeout", type=float, default=60.0, metavar="S",
                        help="abort experiments that take longer (default 60 s)")
    parser.add_argument("--out", type=Path, default=Path("out/calibrate"), metavar="DIR",
                        help="output directory (default out/calibrate; never configs/)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_config_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    _check_out_dir(args.out)
    if args.from_shapes is not None:
        from firmware_host.commands.calibrate_shapes import run_shapes

        status: int = run_shapes(args)
        return status
    if not args.lockstep and args.interface is None:
        raise UserError("say where to calibrate: --lockstep, or --bus INTERFACE --channel CH")
    configs = load_loop_configs(args)
    zero_pose = None if args.zero_pose_deg is None else math.radians(args.zero_pose_deg)
    progress = _ProgressBar(enabled=sys.stderr.isatty() or not args.json)
    summary: dict[str, Any] = {"parameters": {}, "residual_rms": None, "experiments": {},
                               "final_state": None, "out_dir": None, "written": False,
                               "refused": None}
    try:
        experiment_run = _experiments(args, configs, zero_pose, progress)
    except CalibrationAbortedError as err:
        progress.finish()
        summary["refused"] = err.reason
        summary["final_state"] = "FAULT" if err.exit_code == 1 else "INTERRUPTED"
        _emit(args, summary, error=err.reason)
        return err.exit_code
    progress.finish()
    points = experiment_points(experiment_run, configs.arm.pulley_radius_m)
    fit = fit_statics(configs.arm, points,
                      compliance_start_m_per_n=experiment_run.measured_compliance_m_per_n)
    summary.update(_fit_summary(fit, points, experiment_run))
    try:
        check_fit(fit)
        zero_std = math.radians(args.zero_pose_std_deg)
        calibrated = calibrated_configs(configs.arm, configs.control, fit,
                                        experiment_run.zero_pose_tip_angle_rad, zero_std)
        if args.lockstep and zero_pose is None and not args.no_protractor:
            # The protractor is read again after a start-up with the calibrated configs: the
            # pose friction leaves at the zero depends on them (firmware_host.apps.calibrate).
            calibrated = calibrated_configs(configs.arm, configs.control, fit, _zero_pose_read(
                args, configs, calibrated), zero_std)
        summary["parameters"] = calibrated.parameters
        where = "lock-step simulated plant" if args.lockstep else f"{args.interface} bus"
        texts = output.render(calibrated, f"{args.arm_config}, {args.control_config}",
                              f"the equal and differential sweeps on the {where}")
    except FitRefusedError as err:
        summary["refused"] = str(err)
        _emit(args, summary, error=str(err))
        return 3
    except CalibrationAbortedError as err:  # the zero-pose start-up faulted
        summary["refused"] = err.reason
        _emit(args, summary, error=err.reason)
        return err.exit_code
    summary["out_dir"] = str(args.out)
    summary["written"] = True
    output.write(args.out, texts, summary, fit, points)
    _emit(args, summary)
    return 0


def _check_out_dir(out: Path) -> None:
    resolved, shipped = out.resolve(), default_config_path("arm.yaml").parent.resolve()
    if resolved == shipped or shipped in resolved.parents:
        raise UserError(f"--out {out}: the shipped configs are never overwritten; choose "
                        "another directory")


def _experiments(args: argparse.Namespace, configs: LoopConfigs, zero_pose: float | None,
                 progress: _ProgressBar) -> ExperimentRun:
    plan = ExperimentPlan()
    control = with_auto_run(configs.control)
    if args.lockstep:
        from sim.config import load_sim_config

        sim_config = load_sim_config(args.sim_config)
        return run_lockstep(configs.arm, control, configs.bus, sim_config, plan,
                            zero_pose_rad=zero_pose, protractor=not args.no_protractor,
                            progress=progress.update, timeout_s=args.timeout)
    from drivers import BusOpenError, open_bus
    from drivers.config import FrameIds
    from firmware_host.core.executive import Executive

    program = make_program(configs.arm, control, plan)
    try:
        bus = open_bus(configs.bus.bus, FrameIds(configs.bus).controller_receive_ids())
    except BusOpenError as err:
        raise UserError(str(err)) from err
    try:
        executive = Executive(bus, configs.arm, control, configs.bus, experiment=program)
        return run_on_bus(executive, program, control.period_s, zero_pose_rad=zero_pose,
                          progress=progress.update, timeout_s=args.timeout)
    finally:
        bus.shutdown()


def _zero_pose_read(args: argparse.Namespace, configs: LoopConfigs,
                    calibrated: Calibrated) -> float:
    from sim.config import load_sim_config

    return zero_pose_after_startup(calibrated.arm, calibrated.control, configs.bus,
                                   load_sim_config(args.sim_config))


def _fit_summary(fit: StaticsFit, points: list[FitPoints],
                 experiment_run: ExperimentRun) -> dict[str, Any]:
    from controller.calibration.fit import NAMES

    return {
        "residual_rms": fit.residual_rms_m,
        "residual_rms_before": fit.residual_rms_before_m,
        "chi2_reduced": fit.chi2_reduced,
        "experiments": {p.experiment: {"points": p.count, "duration_s": experiment_run
                                       .durations_s.get(p.experiment)} for p in points},
        "final_state": experiment_run.final_state,
        "identifiability": output.identifiability(fit, NAMES),
        "fit_converged": fit.converged,
        "wall_s": experiment_run.wall_s,
        "simulated_s": experiment_run.simulated_s,
    }


def _emit(args: argparse.Namespace, summary: dict[str, Any], error: str | None = None) -> None:
    if args.json:
        print(json.dumps(summary))
    else:
        print_table(summary)
    if error is not None:
        print(f"wirearm calibrate: {error}", file=sys.stderr)


def print_table(summary: dict[str, Any]) -> None:
    parameters = summary.get("parameters") or {}
    if parameters:
        print(f"{'parameter':34s} {'value':>12s} {'std':>10s}  unit")
        for name, entry in parameters.items():
            print(f"{name:34s} {entry['value']:12.5g} {entry['std']:10.2g}  {entry['unit']}")
    for name, entry in (summary.get("experiments") or {}).items():
        duration = entry["duration_s"]
        print(f"experiment {name:12s} {entry['points']:5d} points"
              + (f", {duration:.2f} s" if duration is not None else ""))
    if summary.get("residual_unit") == "noise":
        print(f"residual RMS (in units of the measurement noise): "
              f"{summary['residual_rms_before']:.2f} (input config) -> "
              f"{summary['residual_rms']:.2f} (fitted)")
    elif summary.get("residual_rms") is not None:
        print(f"residual RMS: {1e6 * summary['residual_rms_before']:.1f} um (input config) -> "
              f"{1e6 * summary['residual_rms']:.2f} um (fitted)")
    state = summary.get("final_state")
    print((f"final state: {state}; " if state else "")
          + (f"written to {summary['out_dir']}" if summary.get("written") else
             "nothing written"))


class _ProgressBar:
    """Experiment name, percent and time left on stderr, a few times a second."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._shown = False

    def update(self, status: ProgramStatus, simulated_s: float, wall_s: float) -> None:
        if not self.enabled:
            return
        fraction = status.progress
        left = wall_s * (1.0 - fraction) / fraction if fraction > 0.02 else math.nan
        bar = "#" * round(30 * fraction)
        left_text = "--" if math.isnan(left) else f"{left:4.0f} s"
        sys.stderr.write(f"\r{status.phase:12s} [{bar:<30s}] {100 * fraction:3.0f} %  "
                         f"time left ~{left_text}  (t = {simulated_s:5.1f} s)")
        sys.stderr.flush()
        self._shown = True

    def finish(self) -> None:
        if self._shown:
            sys.stderr.write("\n")
            self._shown = False
