"""Where the commands find the shipped configs: the checkout, or a regular install's copy."""

from __future__ import annotations

from pathlib import Path

from controller.config import load_arm_config
from controller.config.paths import default_config_path, shipped_root


def test_checkout_configs_are_preferred(tmp_path: Path) -> None:
    (tmp_path / "configs").mkdir()
    assert shipped_root(source_root=tmp_path, data_root=tmp_path / "prefix") == tmp_path


def test_regular_install_uses_the_copy_under_share(tmp_path: Path) -> None:
    # A wheel install has no configs/ next to the packages (site-packages), only the data copy.
    root = shipped_root(source_root=tmp_path / "site-packages", data_root=tmp_path / "venv")
    assert root == tmp_path / "venv" / "share" / "wirearm"


def test_default_arm_config_loads() -> None:
    arm = load_arm_config(default_config_path("arm.yaml"))
    assert arm.link_count == 9
