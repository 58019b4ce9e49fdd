"""From a fit to calibrated configs: the arm and control parameters, the acceptance checks and
the YAML texts (complete files, every key, comments saying what was fitted).

What the fit's parameters become in `arm.yaml`:
- joint_stiffness_nm_per_rad, wire_spacing_m, vertebra_mass_kg: as fitted;
- wire_model: chord (the fit uses the exact chord geometry; `ideal` would bias k by the
  chord softening of about 0.6 % per newton of T1 + T2);
- the total wire compliance c (free wire, load cell, routing: only their sum is seen) as an
  effective wire_modulus_pa = wire_free_length_m / (A c), which is how the control law's
  feedforward stretch and tension compliance read it.
`control.yaml` gets zero_pose_tip_angle_rad from the external measurement, and the routing
friction exponent mu*phi as routing_friction_coefficient = mu*phi / routing_wrap_angle_rad
(only the product is seen; the configured wrap angle is kept), which the friction
compensation of the control law uses.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import yaml

from controller.calibration.fit import StaticsFit
from controller.config import ArmConfig, load_section
from controller.control_config import ControlConfig

# Largest relative std (or absolute, for the friction exponent) a written parameter may have.
RELATIVE_STD_LIMITS = {
    "joint_stiffness_nm_per_rad": 0.03,
    "wire_spacing_m": 0.03,
    "vertebra_mass_kg": 0.10,
    "wire_compliance_m_per_n": 0.05,
}
FRICTION_STD_LIMIT = 0.01
CHI2_LIMIT = 100.0  # a model that misses the data by 10x its noise is not a fit
REPORTED = ("joint_stiffness_nm_per_rad", "wire_spacing_m", "vertebra_mass_kg",
            "wire_compliance_m_per_n", "routing_friction_exponent",
            "loadcell_offset_difference_n")

NOT_IDENTIFIABLE = {
    "pulley_radius_m": "encoders measure angle; every length is (angle x radius), so only "
                       "c / r and d / r scale together: kept from the config",
    "wire_free_length_m, wire_diameter_m, series compliance": "only the total compliance from "
                       "pulley to arm is seen; written as an effective wire_modulus_pa",
    "tube_*": "only the joint stiffness k = E I / h0 itself",
    "gravity_m_per_s2": "only the weight m g (the mass is fitted at the configured g)",
    "joint_stop_deg": "the stops fix d sin(stop / 2): d is fitted at the configured stop",
    "base_angle_rad, tip angle": "no internal sensor sees the arm's absolute pose: the zero "
                                 "pose comes from one external measurement",
    "wrap angle, mu": "only their product mu * phi (routing_friction_exponent)",
    "loadcell absolute offsets": "only their difference (bending); the common offset hides in "
                                 "the pulley zero",
}


@dataclass(frozen=True)
class Calibrated:
    arm: ArmConfig
    control: ControlConfig
    parameters: dict[str, dict[str, float | str]]


class FitRefusedError(ValueError):
    """The fit did not converge, or a parameter is too uncertain to write; names it."""


def check_fit(fit: StaticsFit) -> None:
    """Raise FitRefusedError naming the first parameter the fit cannot vouch for."""
    if not fit.converged:
        raise FitRefusedError(f"the fit did not converge in {fit.iterations} iterations; "
                              "nothing written")
    if not fit.chi2_reduced <= CHI2_LIMIT:
        raise FitRefusedError(f"residual: the model misses the data by "
                              f"{math.sqrt(fit.chi2_reduced):.1f}x the measurement noise "
                              f"(RMS {fit.residual_rms_m * 1e6:.1f} um); nothing written")
    for name, limit in RELATIVE_STD_LIMITS.items():
        value = fit.values[name]
        relative = value.std / abs(value.value) if value.value else math.inf
        if not relative <= limit:
            raise FitRefusedError(f"{name} = {value.value:.4g} +- {value.std:.2g} {value.unit}: "
                                  f"relative uncertainty {100 * relative:.1f} % is above "
                                  f"{100 * limit:.0f} %; nothing written")
    friction = fit.values["routing_friction_exponent"]
    if not friction.std <= FRICTION_STD_LIMIT:
        raise FitRefusedError(f"routing_friction_exponent = {friction.value:.4g} +- "
                              f"{friction.std:.2g}: above {FRICTION_STD_LIMIT}; nothing written")


def calibrated_configs(arm: ArmConfig, control: ControlConfig, fit: StaticsFit,
                       zero_pose_rad: float | None, zero_pose_std_rad: float) -> Calibrated:
    """The calibrated arm and control configs, validated by the project's one loader."""
    area = math.pi / 4.0 * arm.wire_diameter_m**2
    compliance = fit.value("wire_compliance_m_per_n")
    arm_fields = {**_fields(arm),
                  "joint_stiffness_nm_per_rad": fit.value("joint_stiffness_nm_per_rad"),
                  "wire_spacing_m": fit.value("wire_spacing_m"),
                  "vertebra_mass_kg": fit.value("vertebra_mass_kg"),
                  "wire_modulus_pa": arm.wire_free_length_m / (area * compliance),
                  "wire_model": "chord"}
    new_arm = load_section(ArmConfig, arm_fields, source="calibrated arm")
    control_fields = _fields(control)
    if control.routing_wrap_angle_rad > 0.0:
        control_fields["routing_friction_coefficient"] = (
            fit.value("routing_friction_exponent") / control.routing_wrap_angle_rad)
    if zero_pose_rad is not None:
        control_fields["zero_pose_tip_angle_rad"] = zero_pose_rad
    new_control = load_section(ControlConfig, control_fields, source="calibrated control")
    parameters = {name: fit.values[name].as_dict() for name in REPORTED}
    series = compliance - arm.wire_compliance_m_per_n
    parameters["series_compliance_m_per_n"] = {
        "value": series, "unit": "m/N", "std": fit.values["wire_compliance_m_per_n"].std}
    if zero_pose_rad is not None:
        parameters["zero_pose_tip_angle_rad"] = {"value": zero_pose_rad, "unit": "rad",
                                                 "std": zero_pose_std_rad}
    return Calibrated(new_arm, new_control, parameters)


def _fields(config: Any) -> dict[str, Any]:
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}


def config_yaml(config: ArmConfig | ControlConfig, header: list[str],
                notes: Mapping[str, str]) -> str:
    """A complete YAML file: every key of `config`, a comment header, `notes` per key."""
    lines = [f"# {line}" if line else "#" for line in header]
    for name, value in _fields(config).items():
        text = f"{name}: {_yaml_value(value)}"
        note = notes.get(name)
        lines.append(f"{text:<40} # {note}" if note else text)
    document = "\n".join(lines) + "\n"
    yaml.safe_load(document)  # our own output must parse: fail here, not in the next command
    return document


def _yaml_value(value: object) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value)  # null, true/false, ints and quoted strings are YAML as well
