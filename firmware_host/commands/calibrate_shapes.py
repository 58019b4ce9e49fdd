"""`wirearm calibrate --from-shapes FILE.csv`: the paper's offline workflow, shapes -> arm.yaml.

Fits joint stiffness, wire spacing, vertebra mass and base angle (or `--fit` a subset) to
measured backbone shapes (controller/calibration/shapes.py has the CSV format) and writes the
same outputs as the online calibration: arm.yaml (fitted keys commented), control.yaml (the
input's, unchanged), calibration.json and calibration.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import controller
from controller.calibration.result import config_yaml
from controller.calibration.shapes import (
    SHAPE_PARAMETERS,
    ShapesFit,
    fit_shapes,
    read_shapes_csv,
)
from controller.config import ArmConfig, load_section
from controller.control_config import ControlConfig
from firmware_host.errors import UserError

PAPER_SHAPES_CSV = Path(controller.__file__).parent / "data" / "paper_exp1_shapes.csv"
# What the paper's Exp. 1 rows can identify: 3 rows of two wire length changes at one T2 fix
# d (with k from the tube's datasheet) and the weight; all four parameters over-fit six numbers.
PAPER_FIT = ("wire_spacing_m", "vertebra_mass_kg")
RELATIVE_STD_LIMIT = 0.10
BASE_ANGLE_STD_LIMIT_RAD = 0.05


def run_shapes(args: argparse.Namespace) -> int:
    from controller.config import load_arm_config
    from controller.control_config import load_control_config
    from firmware_host.commands.calibrate import print_table

    arm = load_arm_config(args.arm_config)
    control = load_control_config(args.control_config)
    if args.no_stops:
        arm = dataclasses.replace(arm, joint_stops_enabled=False)
    path: Path = args.from_shapes
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise UserError(f"--from-shapes {path}: {err.strerror}") from err
    rows = read_shapes_csv(text, arm.link_count, source=str(path))
    names = tuple(args.fit.split(",")) if args.fit else tuple(SHAPE_PARAMETERS)
    fit = fit_shapes(arm, rows, names)
    summary: dict[str, Any] = {
        "parameters": fit.values, "residual_rms": fit.residual_rms_after,
        "residual_rms_before": fit.residual_rms_before, "residual_unit": "noise",
        "experiments": {"shapes": {"points": len(rows), "duration_s": None}},
        "final_state": None, "out_dir": None, "written": False, "refused": None}
    refusal = refusal_reason(fit)
    if refusal is not None:
        summary["refused"] = refusal
        print(json.dumps(summary) if args.json else "")
        if not args.json:
            print_table(summary)
        raise UserError(refusal)
    texts = shapes_texts(fit, arm, control, str(path))
    args.out.mkdir(parents=True, exist_ok=True)
    for name, content in texts.items():
        (args.out / name).write_text(content, encoding="utf-8")
    summary.update(out_dir=str(args.out), written=True)
    (args.out / "calibration.json").write_text(json.dumps(summary, indent=2) + "\n",
                                               encoding="utf-8")
    plot_shapes(args.out / "calibration.png", fit)
    if args.json:
        print(json.dumps(summary))
    else:
        print_table(summary)
        print(f"residual RMS in units of the measurement noise: {fit.residual_rms_before:.2f} "
              f"-> {fit.residual_rms_after:.2f}")
    return 0


def refusal_reason(fit: ShapesFit) -> str | None:
    """Why the fit must not be written (names the parameter), or None."""
    if not fit.converged:
        return "the shapes fit did not converge; nothing written"
    for name, entry in fit.values.items():
        value, std = float(entry["value"]), float(entry["std"])
        if name == "base_angle_rad":
            bad = not std <= BASE_ANGLE_STD_LIMIT_RAD
        else:
            bad = not std <= RELATIVE_STD_LIMIT * abs(value)
        if bad:
            return (f"{name} = {value:.4g} +- {std:.2g} {entry['unit']} is too uncertain "
                    "(these shapes cannot identify it; fit fewer parameters with --fit); "
                    "nothing written")
    return None


def shapes_texts(fit: ShapesFit, arm: ArmConfig, control: ControlConfig,
                 source: str) -> dict[str, str]:
    header = [f"Calibrated by `wirearm calibrate --from-shapes {source}`: fitted keys are",
              "marked; the rest are the input's values."]
    notes = {name: f"fitted from shapes: {float(entry['value']):.5g} +- "
             f"{float(entry['std']):.2g} {entry['unit']}" for name, entry in fit.values.items()}
    fitted = dataclasses.replace(fit.arm, joint_stops_enabled=arm.joint_stops_enabled)
    texts = {"arm.yaml": config_yaml(fitted, header, notes),
             "control.yaml": config_yaml(control, [*header[:1], "control: unchanged."], {})}
    import yaml

    load_section(ArmConfig, yaml.safe_load(texts["arm.yaml"]), source="arm.yaml")
    return texts


def plot_shapes(path: Path, fit: ShapesFit) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(8, 4))
    index = range(len(fit.labels))
    axis.bar([i - 0.2 for i in index], fit.residual_before, width=0.4, label="input config")
    axis.bar([i + 0.2 for i in index], fit.residual_after, width=0.4, label="fitted")
    axis.set_xticks(list(index), fit.labels, rotation=45, ha="right", fontsize=7)
    axis.set_ylabel("model - measured (SI)")
    axis.set_title(f"shapes fit: residual {fit.residual_rms_before:.2f} -> "
                   f"{fit.residual_rms_after:.2f} x noise")
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def paper_shapes_fit(arm: ArmConfig) -> ShapesFit:
    """The fit `wirearm paper` shows: the shipped Exp. 1 CSV, no stops (as the paper)."""
    free = dataclasses.replace(arm, joint_stops_enabled=False)
    rows = read_shapes_csv(PAPER_SHAPES_CSV.read_text(encoding="utf-8"), arm.link_count,
                           source=str(PAPER_SHAPES_CSV))
    return fit_shapes(free, rows, PAPER_FIT)
