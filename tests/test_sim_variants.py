"""The plant family used to score tracking and calibration: each variant is what it says."""

from controller.config import load_arm_config
from sim.config import load_sim_config
from sim.variants import FAMILY, SHIPPED, PlantVariant, apply_variant, sampled_family
from tests.conftest import REPO

CONFIGS = REPO / "configs"


def test_variant_sets_truth_from_model_ratios() -> None:
    base, model = load_sim_config(CONFIGS / "sim.yaml"), load_arm_config(CONFIGS / "arm.yaml")
    variant = PlantVariant("t", stiffness_ratio=1.08, spacing_ratio=0.95, mass_ratio=1.1,
                           friction_coefficient=0.07, compliance_scale=2.0, tip_mass_kg=0.015,
                           tip_mass_at_s=3.0, seed=9)
    config = apply_variant(base, model, variant)
    assert abs(config.arm.joint_stiffness / model.joint_stiffness - 1.08) < 1e-12
    assert abs(config.arm.wire_spacing_m / model.wire_spacing_m - 0.95) < 1e-12
    assert abs(config.arm.vertebra_mass_kg / model.vertebra_mass_kg - 1.1) < 1e-12
    assert config.friction.coefficient == 0.07 and config.friction.enabled
    assert config.wires.series_compliance_m_per_n == 2.0 * base.wires.series_compliance_m_per_n
    (weight,) = config.scenario.tip_loads
    assert weight.at_s == 3.0 and abs(weight.fey_n + 0.015 * 9.81) < 1e-12
    assert config.seed == 9 and config.validate() == [] and config.arm.validate() == []


def test_shipped_variant_is_the_shipped_plant() -> None:
    base, model = load_sim_config(CONFIGS / "sim.yaml"), load_arm_config(CONFIGS / "arm.yaml")
    config = apply_variant(base, model, SHIPPED)
    assert abs(config.arm.joint_stiffness - base.arm.joint_stiffness) < 1e-12
    assert abs(config.arm.wire_spacing_m - base.arm.wire_spacing_m) < 1e-12
    assert abs(config.arm.vertebra_mass_kg - base.arm.vertebra_mass_kg) < 1e-12


def test_sampled_family_is_deterministic_and_inside_the_box() -> None:
    first, again = sampled_family(20, seed=4), sampled_family(20, seed=4)
    assert first == again and first != sampled_family(20, seed=5)
    for variant in (*first, *FAMILY):
        assert 0.92 <= variant.stiffness_ratio <= 1.08
        assert 0.95 <= variant.spacing_ratio <= 1.05
        assert 0.90 <= variant.mass_ratio <= 1.10
        assert 0.03 <= variant.friction_coefficient <= 0.08
        assert 0.5 <= variant.compliance_scale <= 2.0
        assert 0.0 <= variant.tip_mass_kg <= 0.020
