"""Where the shipped configuration files are: one answer for every command's defaults."""

from __future__ import annotations

import sysconfig
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parents[2]
INSTALLED_SUBDIR = ("share", "wirearm")  # where the wheel puts configs/ (pyproject data-files)


def shipped_root(source_root: Path = SOURCE_ROOT, data_root: Path | None = None) -> Path:
    """The directory holding `configs/`: the source tree when running from a checkout or an
    editable install, else the copy a regular install puts under <prefix>/share/wirearm.
    Relative paths inside the configs (a drive's EDS file) resolve against it."""
    if (source_root / "configs").is_dir():
        return source_root
    data = Path(sysconfig.get_path("data")) if data_root is None else data_root
    return data.joinpath(*INSTALLED_SUBDIR)


def default_config_path(name: str) -> Path:
    """A shipped config file by name, e.g. `default_config_path("arm.yaml")`."""
    return shipped_root() / "configs" / name
