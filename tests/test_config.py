"""The config loader: one clear error naming file, key, value and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config import ArmConfig, ConfigError, describe_schema, load_arm_config
from tests.conftest import REPO


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "arm.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_shipped_arm_config_is_the_papers_arm() -> None:
    arm = load_arm_config(REPO / "configs" / "arm.yaml")
    assert arm.link_count == 9
    assert arm.link_length_m == pytest.approx(0.015)
    assert arm.joint_stiffness == pytest.approx(0.1016, abs=1e-4)
    assert arm.wire_spacing_m == pytest.approx(0.01076)
    assert arm == ArmConfig()  # the file states the schema's defaults explicitly


@pytest.mark.parametrize(("text", "key", "fragment"), [
    ("link_count: 0\n", "link_count", "out of range"),
    ("link_count: 2.5\n", "link_count", "integer"),
    ("joint_gap_m: -0.001\n", "joint_gap_m", "out of range"),
    ("joint_gap_m: abc\n", "joint_gap_m", "must be a number"),
    ("wire_model: rubber\n", "wire_model", "one of 'ideal', 'chord'"),
    ("vertebra_lenght_m: 0.01\n", "vertebra_lenght_m", "unknown key"),
    ("gravity_direction: [0.0, -2.0]\n", "gravity_direction", "unit vector"),
    ("gravity_direction: [0.0]\n", "gravity_direction", "list of 2"),
    ("tube_inner_diameter_m: 0.003\n", "tube_inner_diameter_m", "below tube_outer"),
    ("pretension_n: 25\n", "pretension_n", "below max_tension_n"),
    ("joint_stops_enabled: 1\n", "joint_stops_enabled", "true or false"),
    ("tube_modulus_pa: .nan\n", "tube_modulus_pa", "finite"),
    ("wire_model: chord\njoint_stop_deg: 40\n", "joint_stop_deg", "chord"),
])
def test_bad_values_name_file_key_and_value(tmp_path: Path, text: str, key: str,
                                            fragment: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        load_arm_config(path)
    message = str(caught.value)
    assert message.startswith(str(path))
    assert caught.value.key == key
    assert fragment in message


def test_scientific_notation_is_a_number(tmp_path: Path) -> None:
    assert load_arm_config(_write(tmp_path, "tube_modulus_pa: 1.6e9\n")).tube_modulus_pa == 1.6e9


def test_missing_and_malformed_files_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        load_arm_config(tmp_path / "absent.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_arm_config(_write(tmp_path, "link_count: [1,\n"))
    with pytest.raises(ConfigError, match="must be a mapping"):
        load_arm_config(_write(tmp_path, "- 1\n- 2\n"))


def test_explicit_stiffness_overrides_the_tube() -> None:
    arm = ArmConfig(joint_stiffness_nm_per_rad=0.2)
    assert arm.joint_stiffness == 0.2


def test_schema_is_described_with_units() -> None:
    lines = describe_schema(ArmConfig)
    assert any(line.startswith("joint_gap_m: 0.0025;") and "0.5] m." in line for line in lines)
