"""A family of simulated plants that differ from the controller's model the way real arms do.

Each `PlantVariant` names how its truth differs from the model arm (`configs/arm.yaml`):
joint stiffness, wire spacing and vertebra mass as ratios truth / model, the capstan friction
coefficient, the series compliance as a multiple of the shipped plant's, and an unknown tip
weight hung at some time. `apply_variant` builds the plant's `SimConfig` from a base one
(the shipped `configs/sim.yaml`), so devices, noise and everything else stay as shipped.

The family spans what issue 14 asks a controller to hold on: stiffness +-8 %, spacing +-5 %,
mass +-10 %, friction 0.03-0.08, series compliance x0.5-x2, a tip weight up to 20 g. `FAMILY`
holds the corners that stress each direction plus the shipped plant; `sampled_family(n, seed)`
draws more, uniformly inside the same box, for checks on plants nobody tuned on.

Only benchmarks, tests and calibration acceptance runs use this: truth is for scoring, the
controller never sees it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from controller.config import ArmConfig
from sim.config import SimConfig, TipLoadStep

GRAVITY_M_PER_S2 = 9.81
STIFFNESS_RANGE = (0.92, 1.08)
SPACING_RANGE = (0.95, 1.05)
MASS_RANGE = (0.90, 1.10)
FRICTION_RANGE = (0.03, 0.08)
COMPLIANCE_RANGE = (0.5, 2.0)
TIP_MASS_RANGE_KG = (0.0, 0.020)


@dataclass(frozen=True)
class PlantVariant:
    """How one plant's truth differs from the model (ratios are truth / model)."""

    name: str
    stiffness_ratio: float = 1.0
    spacing_ratio: float = 1.0
    mass_ratio: float = 1.0
    friction_coefficient: float = 0.05
    compliance_scale: float = 1.0          # x the base plant's series compliance
    tip_mass_kg: float = 0.0               # an unknown weight hung at the tip ...
    tip_mass_at_s: float = 6.0             # ... from this time on
    seed: int = 1

    def describe(self) -> str:
        return (f"k x{self.stiffness_ratio:.3f}, d x{self.spacing_ratio:.3f}, "
                f"m x{self.mass_ratio:.3f}, mu {self.friction_coefficient:.3f}, "
                f"c x{self.compliance_scale:.2f}, tip {1e3 * self.tip_mass_kg:.0f} g "
                f"@ {self.tip_mass_at_s:.1f} s")


def apply_variant(base: SimConfig, model: ArmConfig, variant: PlantVariant) -> SimConfig:
    """The plant config of `variant`: the base plant with its truth arm, friction, series
    compliance, seed and tip weight replaced (the base's own tip loads are kept)."""
    arm = dataclasses.replace(
        base.arm,
        joint_stiffness_nm_per_rad=model.joint_stiffness * variant.stiffness_ratio,
        wire_spacing_m=model.wire_spacing_m * variant.spacing_ratio,
        vertebra_mass_kg=model.vertebra_mass_kg * variant.mass_ratio)
    friction = dataclasses.replace(base.friction, enabled=variant.friction_coefficient > 0.0,
                                   coefficient=variant.friction_coefficient)
    wires = dataclasses.replace(base.wires, series_compliance_m_per_n=(
        base.wires.series_compliance_m_per_n * variant.compliance_scale))
    tip_loads = base.scenario.tip_loads
    if variant.tip_mass_kg > 0.0:
        weight = TipLoadStep(at_s=variant.tip_mass_at_s, fex_n=0.0,
                             fey_n=-variant.tip_mass_kg * GRAVITY_M_PER_S2, me_nm=0.0)
        tip_loads = (*tip_loads, weight)
    scenario = dataclasses.replace(base.scenario, tip_loads=tip_loads)
    return dataclasses.replace(base, seed=variant.seed, arm=arm, friction=friction, wires=wires,
                               scenario=scenario)


_MODEL = ArmConfig()  # the paper's arm, as configs/arm.yaml ships it
# configs/sim.yaml's truth against that model, with the demo's 10 g weight at 6 s.
SHIPPED = PlantVariant("shipped", stiffness_ratio=0.1046 / _MODEL.joint_stiffness,
                       spacing_ratio=0.01044 / _MODEL.wire_spacing_m,
                       mass_ratio=0.00294 / _MODEL.vertebra_mass_kg, friction_coefficient=0.05,
                       tip_mass_kg=0.010, tip_mass_at_s=6.0)

FAMILY: tuple[PlantVariant, ...] = (
    SHIPPED,
    PlantVariant("stiff-heavy-sticky", stiffness_ratio=1.08, spacing_ratio=0.95, mass_ratio=1.10,
                 friction_coefficient=0.08, compliance_scale=2.0, tip_mass_kg=0.015,
                 tip_mass_at_s=3.0, seed=2),
    PlantVariant("soft-light-slick", stiffness_ratio=0.92, spacing_ratio=1.05, mass_ratio=0.90,
                 friction_coefficient=0.03, compliance_scale=0.5, tip_mass_kg=0.020,
                 tip_mass_at_s=8.0, seed=3),
    PlantVariant("soft-narrow-stretchy", stiffness_ratio=0.92, spacing_ratio=0.95,
                 mass_ratio=1.10, friction_coefficient=0.08, compliance_scale=2.0,
                 tip_mass_kg=0.0, seed=4),
    PlantVariant("stiff-wide-rigid", stiffness_ratio=1.08, spacing_ratio=1.05, mass_ratio=0.90,
                 friction_coefficient=0.03, compliance_scale=0.5, tip_mass_kg=0.020,
                 tip_mass_at_s=1.0, seed=5),
    PlantVariant("nominal-heavy-load", tip_mass_kg=0.020, tip_mass_at_s=5.0, seed=6),
)


def sampled_family(count: int, seed: int = 0) -> tuple[PlantVariant, ...]:
    """`count` plants drawn uniformly inside the family's box (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    variants = []
    for index in range(count):
        def draw(bounds: tuple[float, float]) -> float:
            return float(rng.uniform(*bounds))

        variants.append(PlantVariant(
            f"sampled-{seed}-{index}", stiffness_ratio=draw(STIFFNESS_RANGE),
            spacing_ratio=draw(SPACING_RANGE), mass_ratio=draw(MASS_RANGE),
            friction_coefficient=draw(FRICTION_RANGE),
            compliance_scale=float(np.exp(rng.uniform(*np.log(COMPLIANCE_RANGE)))),
            tip_mass_kg=draw(TIP_MASS_RANGE_KG), tip_mass_at_s=draw((0.5, 10.0)),
            seed=1000 * seed + index + 10))
    return tuple(variants)


def variant_by_name(name: str) -> PlantVariant:
    for variant in FAMILY:
        if variant.name == name:
            return variant
    raise ValueError(f"unknown plant variant {name!r}; known: "
                     + ", ".join(v.name for v in FAMILY))
