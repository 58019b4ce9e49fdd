"""Configuration schemas and the one loader (YAML -> frozen dataclasses)."""

from controller.config.arm import ArmConfig, load_arm_config
from controller.config.schema import ConfigError, describe_schema, load_section, load_yaml, spec

__all__ = [
    "ArmConfig",
    "ConfigError",
    "describe_schema",
    "load_arm_config",
    "load_section",
    "load_yaml",
    "spec",
]
