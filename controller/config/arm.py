"""The arm's physical parameters (`configs/arm.yaml`), in SI units.

Defaults are the paper's arm (Li, Du, Yu, Ren) with the conventions of `shared/model-notes.md`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from controller.config.schema import load_yaml, spec

WIRE_MODELS = ("ideal", "chord")


@dataclass(frozen=True)
class ArmConfig:
    """Geometry, stiffness, mass and wiring of the planar wire-driven arm."""

    link_count: int = spec(default=9, min=1, max=64, doc="moving links N (vertebrae excl. base)")
    vertebra_length_m: float = spec(default=0.0125, unit="m", min=0.0, min_exclusive=True,
                                    max=1.0, doc="rigid vertebra length H")
    joint_gap_m: float = spec(default=0.0025, unit="m", min=0.0, min_exclusive=True, max=0.5,
                              doc="gap h0 between vertebrae (the bending part of the tube)")
    joint_stop_deg: float = spec(default=14.25, unit="deg", min=0.0, min_exclusive=True,
                                 max=89.0, doc="joint stop |theta_i| <= this")
    joint_stops_enabled: bool = spec(default=True, doc="enforce the joint stops (contact)")
    vertebra_mass_kg: float = spec(default=0.00283, unit="kg", min=0.0, max=10.0,
                                   doc="mass of one vertebra, lumped at the link midpoint")
    tube_outer_diameter_m: float = spec(default=0.0021, unit="m", min=0.0, min_exclusive=True,
                                        max=0.1, doc="elastic tube outer diameter")
    tube_inner_diameter_m: float = spec(default=0.0020, unit="m", min=0.0, max=0.1,
                                        doc="elastic tube inner diameter")
    tube_modulus_pa: float = spec(default=1.5e9, unit="Pa", min=0.0, min_exclusive=True,
                                  max=1e12, doc="Young's modulus of the tube")
    joint_stiffness_nm_per_rad: float | None = spec(
        default=None, unit="N*m/rad", min=0.0, min_exclusive=True, max=1e3,
        doc="explicit joint stiffness; null derives E*I/h0 from the tube")
    wire_spacing_m: float = spec(default=0.01076, unit="m", min=0.0, min_exclusive=True,
                                 max=0.5, doc="spacing d between the two wires (+-d/2)")
    wire_diameter_m: float = spec(default=0.0005, unit="m", min=0.0, min_exclusive=True,
                                  max=0.01, doc="steel wire diameter")
    wire_modulus_pa: float = spec(default=200e9, unit="Pa", min=0.0, min_exclusive=True,
                                  max=1e12, doc="Young's modulus of the wire")
    wire_free_length_m: float = spec(default=0.5, unit="m", min=0.0, min_exclusive=True,
                                     max=20.0, doc="wire length from pulley to tip that stretches")
    pulley_radius_m: float = spec(default=0.01, unit="m", min=0.0, min_exclusive=True, max=1.0,
                                  doc="motor pulley radius")
    pretension_n: float = spec(default=2.0, unit="N", min=0.0, max=1000.0,
                               doc="pretension Tp held on the slack-side wire")
    max_tension_n: float = spec(default=20.0, unit="N", min=0.0, min_exclusive=True,
                                max=5000.0, doc="largest tension the model may ask for")
    gravity_m_per_s2: float = spec(default=9.81, unit="m/s^2", min=0.0, max=100.0)
    gravity_direction: tuple[float, float] = spec(default=(0.0, -1.0),
                                                  doc="unit vector of gravity in the arm frame")
    base_angle_rad: float = spec(default=0.0, unit="rad", min=-math.pi, max=math.pi,
                                 doc="base orientation alpha_0")
    wire_model: str = spec(default="ideal", choices=WIRE_MODELS,
                           doc="ideal: paper's idealisation; chord: exact straight chords")

    def validate(self) -> list[tuple[str, object, str]]:
        problems: list[tuple[str, object, str]] = []
        if self.tube_inner_diameter_m >= self.tube_outer_diameter_m:
            problems.append(("tube_inner_diameter_m", self.tube_inner_diameter_m,
                             f"must be below tube_outer_diameter_m = {self.tube_outer_diameter_m}"))
        norm = math.hypot(*self.gravity_direction)
        if abs(norm - 1.0) > 1e-6:
            problems.append(("gravity_direction", self.gravity_direction,
                             "must be a unit vector (length 1)"))
        if self.pretension_n >= self.max_tension_n:
            problems.append(("pretension_n", self.pretension_n,
                             f"must be below max_tension_n = {self.max_tension_n}"))
        # The chord h0*cos(t/2) - d*sin(t/2) reaches zero at 2*atan(h0/d): past it the holes
        # of neighbouring faces would meet and the chord formula has no physical meaning.
        chord_limit_deg = math.degrees(2.0 * math.atan(self.joint_gap_m / self.wire_spacing_m))
        if self.wire_model == "chord" and self.joint_stop_deg > chord_limit_deg:
            problems.append(("joint_stop_deg", self.joint_stop_deg,
                             f"with wire_model 'chord' must be <= {chord_limit_deg:.2f} deg "
                             "(faces would cross the wire holes)"))
        return problems

    @property
    def link_length_m(self) -> float:
        """L = H + h0, pin to pin."""
        return self.vertebra_length_m + self.joint_gap_m

    @property
    def joint_stop_rad(self) -> float:
        return math.radians(self.joint_stop_deg)

    @property
    def joint_stiffness(self) -> float:
        """k = E*I/h0 in N*m/rad unless given explicitly."""
        if self.joint_stiffness_nm_per_rad is not None:
            return self.joint_stiffness_nm_per_rad
        second_moment = math.pi / 64.0 * (self.tube_outer_diameter_m**4
                                          - self.tube_inner_diameter_m**4)
        return self.tube_modulus_pa * second_moment / self.joint_gap_m

    @property
    def link_weight_n(self) -> float:
        return self.vertebra_mass_kg * self.gravity_m_per_s2

    @property
    def wire_offsets_m(self) -> tuple[float, float]:
        """Hole offsets e of wire 1 (upper, +d/2) and wire 2 (lower, -d/2)."""
        half = 0.5 * self.wire_spacing_m
        return (half, -half)

    @property
    def wire_axial_stiffness_n(self) -> float:
        """E_w * A_w of one wire, N."""
        return self.wire_modulus_pa * math.pi / 4.0 * self.wire_diameter_m**2

    @property
    def wire_compliance_m_per_n(self) -> float:
        """Stretch of the free wire per newton, l / (E_w A_w)."""
        return self.wire_free_length_m / self.wire_axial_stiffness_n


def load_arm_config(path: str | Path) -> ArmConfig:
    return load_yaml(ArmConfig, path)
