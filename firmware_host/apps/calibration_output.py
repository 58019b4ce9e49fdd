"""Write a calibration: arm.yaml, control.yaml, calibration.json and calibration.png in DIR.

Everything is rendered and checked in memory first (the YAML texts are re-read by the
project's loader and the control law is built from them); only then are the files written, so
a refusal or an error leaves DIR as it was.
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from controller.calibration.fit import StaticsFit
from controller.calibration.points import FitPoints
from controller.calibration.result import (
    NOT_IDENTIFIABLE,
    Calibrated,
    config_yaml,
)
from controller.config import ArmConfig, load_section
from controller.control_config import ControlConfig
from controller.control_law import TensionController


def render(calibrated: Calibrated, source: str, fitted_from: str) -> dict[str, str]:
    """{file name: text} of the two YAML files, checked with the loaders and the control law."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    params = calibrated.parameters

    def note(name: str, scale: float = 1.0, unit: str = "") -> str:
        value = params[name]
        return (f"fitted by wirearm calibrate: {float(value['value']) * scale:.5g} +- "
                f"{float(value['std']) * scale:.2g} {unit or value['unit']}")

    header = [f"Calibrated by `wirearm calibrate` on {stamp} from {fitted_from}",
              f"(input: {source}). Keys marked 'fitted' were identified; the rest are the",
              "input's values (docs/calibration.md says which cannot be identified)."]
    compliance = params["wire_compliance_m_per_n"]
    arm_notes = {
        "joint_stiffness_nm_per_rad": note("joint_stiffness_nm_per_rad"),
        "wire_spacing_m": note("wire_spacing_m"),
        "vertebra_mass_kg": note("vertebra_mass_kg"),
        "wire_modulus_pa": (f"effective: fitted total wire compliance {compliance['value']:.4g}"
                            f" +- {compliance['std']:.2g} m/N (wire + load cell + routing)"),
        "wire_model": "the fit's model (exact chord geometry)",
    }
    friction = params["routing_friction_exponent"]
    control_header = [*header, f"Routing friction: mu * phi = {friction['value']:.4g} +- "
                      f"{friction['std']:.2g} (T_arm = T_cell exp(-+mu phi) reeling in / paying"
                      " out), written as routing_friction_coefficient over the wrap angle."]
    control_notes = {"routing_friction_coefficient": (
        f"fitted by wirearm calibrate: mu * phi = {friction['value']:.4g} +- "
        f"{friction['std']:.2g}, over routing_wrap_angle_rad")}
    if "zero_pose_tip_angle_rad" in params:
        zero = params["zero_pose_tip_angle_rad"]
        control_notes["zero_pose_tip_angle_rad"] = (
            f"measured externally at the pulley zero: +- {float(zero['std']):.2g} rad")
    arm_text = config_yaml(calibrated.arm, header, arm_notes)
    control_text = config_yaml(calibrated.control, control_header, control_notes)
    arm = load_section(ArmConfig, yaml.safe_load(arm_text), source="arm.yaml")
    control = load_section(ControlConfig, yaml.safe_load(control_text), source="control.yaml")
    TensionController(arm, control)  # zero pose reachable, compliance invertible, ...
    return {"arm.yaml": arm_text, "control.yaml": control_text}


def write(out_dir: Path, texts: Mapping[str, str], summary: Mapping[str, Any],
          fit: StaticsFit | None, points: Sequence[FitPoints]) -> list[Path]:
    """Write the files (texts, calibration.json, calibration.png); returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in texts.items():
        path = out_dir / name
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    json_path = out_dir / "calibration.json"
    json_path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    paths.append(json_path)
    if fit is not None and points:
        paths.append(plot_fit(out_dir / "calibration.png", fit, points))
    return paths


def identifiability(fit: StaticsFit, names: Sequence[str]) -> dict[str, Any]:
    """The identifiability part of calibration.json: strong correlations, conditioning."""
    pairs = {}
    for i, first in enumerate(names):
        for j in range(i + 1, len(names)):
            value = float(fit.correlation[i, j])
            if abs(value) >= 0.9:
                pairs[f"{first}/{names[j]}"] = round(value, 3)
    singular = fit.singular_values
    return {"strong_correlations": pairs,
            "condition_number": float(singular[0] / singular[-1]),
            "not_identifiable": NOT_IDENTIFIABLE}


def plot_fit(path: Path, fit: StaticsFit, points: Sequence[FitPoints]) -> Path:
    """Measured vs fitted reel-in per experiment, and the residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, len(points), figsize=(6 * len(points), 7), squeeze=False)
    for column, p in enumerate(points):
        predicted, before = fit.predicted_m[p.experiment], fit.before_m[p.experiment]
        top, bottom = axes[0, column], axes[1, column]
        if p.common_only:
            x = p.tension_n.mean(axis=1)
            top.plot(x, 1e3 * p.reel_in_m.mean(axis=1), ".", label="measured")
            top.plot(x, 1e3 * predicted.mean(axis=1), "-", label="fitted")
            top.plot(x, 1e3 * before.mean(axis=1), ":", label="input config")
            top.set_xlabel("mean cell tension (N)")
            top.set_ylabel("mean reel-in (mm)")
            residual = (p.reel_in_m - predicted).mean(axis=1, keepdims=True)
        else:
            x = p.tension_n[:, 0] - p.tension_n[:, 1]
            top.plot(x, 1e3 * (p.reel_in_m[:, 0] - p.reel_in_m[:, 1]), ".", label="measured")
            top.plot(x, 1e3 * (predicted[:, 0] - predicted[:, 1]), "-", label="fitted")
            top.plot(x, 1e3 * (before[:, 0] - before[:, 1]), ":", label="input config")
            top.set_xlabel("cell tension difference T1 - T2 (N)")
            top.set_ylabel("reel-in difference s1 - s2 (mm)")
            residual = p.reel_in_m - predicted
        top.set_title(f"{p.experiment} sweep ({p.count} points)")
        top.legend()
        for wire in range(residual.shape[1]):
            bottom.plot(p.time_s, 1e6 * residual[:, wire], ".", ms=3,
                        label="mean" if p.common_only else f"wire {wire + 1}")
        bottom.axhline(0.0, color="k", lw=0.5)
        bottom.set_xlabel("time (s)")
        bottom.set_ylabel("residual (um)")
        bottom.legend()
    figure.suptitle(f"wirearm calibrate: residual RMS {1e6 * fit.residual_rms_before_m:.0f} um "
                    f"(input config) -> {1e6 * fit.residual_rms_m:.1f} um (fitted)")
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path
