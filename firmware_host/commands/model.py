"""`wirearm shape` (forward statics) and `wirearm solve` (inverse statics).

`--json` prints exactly one JSON object on stdout; its keys are a public contract, documented
in docs/model.md. Keep them stable.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from controller.config import ArmConfig, load_arm_config
from controller.forward import ForwardSolution, forward_statics
from controller.inverse import InverseSolution, InverseStatics, Target
from controller.kinematics import (
    joint_positions_m,
    link_angles_rad,
    pulley_angle_rad,
    pulley_reel_in_m,
    tip_pose,
    wire_length_change_m,
)
from controller.statics import TipLoad
from firmware_host.commands.common import add_config_option


def finite_float(text: str) -> float:
    """argparse type: a finite number (rejects nan and inf with one clear message)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    add_config_option(parser, "arm", ["--config"])


def add_load_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("tip load (world frame, +y up)")
    group.add_argument("--fex", type=finite_float, default=0.0, metavar="N",
                       help="tip force x, N")
    group.add_argument("--fey", type=finite_float, default=0.0, metavar="N",
                       help="tip force y, N (a hung weight is negative)")
    group.add_argument("--me", type=finite_float, default=0.0, metavar="NM",
                       help="tip couple, N*m")
    group.add_argument("--no-stops", action="store_true",
                       help="disable the joint stops (as the paper's simulation did)")


def register(subparsers: Any) -> None:
    shape = subparsers.add_parser("shape", help="forward statics: tensions and loads -> shape")
    shape.add_argument("--t1", type=finite_float, required=True, metavar="N",
                       help="tension of wire 1 (upper), N")
    shape.add_argument("--t2", type=finite_float, required=True, metavar="N",
                       help="tension of wire 2 (lower), N")
    add_load_arguments(shape)
    add_config_argument(shape)
    shape.add_argument("--json", action="store_true", help="print one JSON object")
    shape.add_argument("--plot", type=Path, metavar="PNG", help="draw the backbone to a PNG")
    shape.set_defaults(func=run_shape)

    solve = subparsers.add_parser("solve", help="inverse statics: tip target and loads -> tensions")
    target = solve.add_mutually_exclusive_group(required=True)
    target.add_argument("--tip-angle-deg", type=finite_float, metavar="A")
    target.add_argument("--tip-x-mm", type=finite_float, metavar="X")
    target.add_argument("--tip-y-mm", type=finite_float, metavar="Y")
    target.add_argument("--tip-xy-mm", type=finite_float, nargs=2, metavar=("X", "Y"))
    add_load_arguments(solve)
    solve.add_argument("--pretension", type=finite_float, metavar="N",
                       help="tension held on the slack-side wire (default: from the config)")
    add_config_argument(solve)
    solve.add_argument("--json", action="store_true", help="print one JSON object")
    solve.add_argument("--plot", type=Path, metavar="PNG", help="draw the backbone to a PNG")
    solve.set_defaults(func=run_solve)


def _arm_and_load(args: argparse.Namespace) -> tuple[ArmConfig, TipLoad]:
    arm = load_arm_config(args.arm_config)
    if args.no_stops:
        arm = dataclasses.replace(arm, joint_stops_enabled=False)
    return arm, TipLoad(fex_n=args.fex, fey_n=args.fey, me_nm=args.me)


def shape_report(arm: ArmConfig, tension_n: tuple[float, float],
                 solution: ForwardSolution) -> dict[str, Any]:
    """The `wirearm shape --json` object (public contract, docs/model.md)."""
    theta = solution.theta_rad
    length_change = wire_length_change_m(theta, arm)
    reel_in = pulley_reel_in_m(length_change, np.asarray(tension_n), arm)
    return {
        "theta_rad": theta.tolist(),
        "alpha_rad": link_angles_rad(theta, arm.base_angle_rad).tolist(),
        "tip": tip_pose(theta, arm).as_dict(),
        "wire_length_change_m": length_change.tolist(),
        "at_stop": solution.at_stop,
        "stop_side": [int(side) for side in solution.stop_side],
        "contact_torque_nm": solution.contact_torque_nm.tolist(),
        "tension_n": list(tension_n),
        "pulley_angle_rad": pulley_angle_rad(reel_in, arm).tolist(),
        "iterations": solution.iterations,
    }


def solve_report(arm: ArmConfig, solution: InverseSolution) -> dict[str, Any]:
    """The `wirearm solve --json` object (public contract, docs/model.md)."""
    theta = solution.theta_rad
    return {
        "tension_n": solution.tension_n.tolist(),
        "reachable": solution.reachable,
        "theta_rad": theta.tolist(),
        "alpha_rad": link_angles_rad(theta, arm.base_angle_rad).tolist(),
        "tip": solution.tip.as_dict(),
        "wire_length_change_m": solution.wire_length_change_m.tolist(),
        "pulley_angle_rad": solution.pulley_angle_rad.tolist(),
        "at_stop": [bool(side != 0) for side in solution.stop_side],
        "moment_nm": solution.moment_nm,
        "target_error": solution.target_error.tolist(),
        "converged": solution.converged,
    }


def run_shape(args: argparse.Namespace) -> int:
    arm, load = _arm_and_load(args)
    tension = (args.t1, args.t2)
    solution = forward_statics(arm, tension, load)
    report = shape_report(arm, tension, solution)
    if args.plot:
        plot_backbone(arm, solution.theta_rad, args.plot,
                      f"T1 = {args.t1:g} N, T2 = {args.t2:g} N")
    if args.json:
        print(json.dumps(report))
        return 0
    _print_shape(report)
    return 0


def _target_from_args(args: argparse.Namespace) -> Target:
    if args.tip_angle_deg is not None:
        return Target.tip_angle(math.radians(args.tip_angle_deg))
    if args.tip_x_mm is not None:
        return Target.tip_x(args.tip_x_mm * 1e-3)
    if args.tip_y_mm is not None:
        return Target.tip_y(args.tip_y_mm * 1e-3)
    x_mm, y_mm = args.tip_xy_mm
    return Target.tip_xy(x_mm * 1e-3, y_mm * 1e-3)


def run_solve(args: argparse.Namespace) -> int:
    arm, load = _arm_and_load(args)
    if args.pretension is not None and not 0.0 <= args.pretension < arm.max_tension_n:
        raise ValueError(f"--pretension {args.pretension:g} N must be in [0, "
                         f"{arm.max_tension_n:g}) N (max_tension_n of {args.arm_config})")
    inverse = InverseStatics(arm, pretension_n=args.pretension)
    solution = inverse.solve(_target_from_args(args), load)
    report = solve_report(arm, solution)
    if args.plot:
        plot_backbone(arm, solution.theta_rad, args.plot,
                      "T1 = {:.3f} N, T2 = {:.3f} N".format(*solution.tension_n))
    if args.json:
        print(json.dumps(report))
    else:
        _print_solve(report)
    if not solution.reachable:
        print("wirearm solve: error: target not reachable; the nearest reachable solution is "
              "shown", file=sys.stderr)
        return 3
    return 0


def _print_shape(report: dict[str, Any]) -> None:
    tip = report["tip"]
    print(f"tip: x = {tip['x_m'] * 1e3:.2f} mm, y = {tip['y_m'] * 1e3:.2f} mm, "
          f"angle = {math.degrees(tip['angle_rad']):.2f} deg")
    print("joint angles (deg): " + " ".join(
        f"{math.degrees(t):6.2f}{'*' if s else ' '}"
        for t, s in zip(report["theta_rad"], report["at_stop"], strict=True)))
    print("  (* at a joint stop)")
    dl1, dl2 = (1e3 * v for v in report["wire_length_change_m"])
    print(f"wire length change: upper {dl1:.3f} mm, lower {dl2:.3f} mm")


def _print_solve(report: dict[str, Any]) -> None:
    t1, t2 = report["tension_n"]
    print(f"tensions: T1 = {t1:.4f} N, T2 = {t2:.4f} N   reachable: {report['reachable']}")
    _print_shape(report)
    p1, p2 = report["pulley_angle_rad"]
    print(f"pulley angles: motor 1 {math.degrees(p1):.2f} deg, motor 2 {math.degrees(p2):.2f} deg")


def plot_backbone(arm: ArmConfig, theta_rad: np.ndarray, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points_mm = 1e3 * joint_positions_m(theta_rad, arm.link_length_m, arm.base_angle_rad)
    figure, axes = plt.subplots(figsize=(6, 4))
    axes.plot(points_mm[:, 0], points_mm[:, 1], "o-")
    axes.set_aspect("equal")
    axes.set_xlabel("x (mm)")
    axes.set_ylabel("y (mm)")
    axes.set_title(title)
    axes.grid(True)
    figure.savefig(path, dpi=100)
    plt.close(figure)
