"""Typed configuration schema: one loader from YAML into frozen dataclasses.

Every configuration section is a frozen dataclass whose fields carry a `spec(...)` in their
metadata (unit, allowed range or choices, description). `load_section` is the single place
where untrusted mappings are checked: unknown keys, wrong types, out-of-range values and
cross-field inconsistencies all raise one `ConfigError` that names the file, the key, the value
and what is allowed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml


class ConfigError(ValueError):
    """A configuration file or mapping that does not satisfy its schema."""

    def __init__(self, source: str, key: str, value: object, allowed: str) -> None:
        self.source = source
        self.key = key
        self.value = value
        self.allowed = allowed
        super().__init__(f"{source}: {key} = {value!r}: {allowed}")


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """What a configuration field holds and which values are allowed."""

    unit: str = ""
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    choices: tuple[str, ...] | None = None
    doc: str = ""

    def allowed(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        low = "-inf" if self.min is None else f"{self.min:g}"
        high = "inf" if self.max is None else f"{self.max:g}"
        left = "(" if self.min_exclusive or self.min is None else "["
        unit = f" {self.unit}" if self.unit else ""
        return f"a number in {left}{low}, {high}]{unit}"


def spec(
    *,
    default: Any = dataclasses.MISSING,
    unit: str = "",
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
    choices: Sequence[str] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with its schema entry in the metadata."""
    field_spec = FieldSpec(
        unit=unit,
        min=min,
        max=max,
        min_exclusive=min_exclusive,
        choices=None if choices is None else tuple(choices),
        doc=doc,
    )
    metadata = {"spec": field_spec}
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple default for sequence fields")
    return dataclasses.field(default=default, metadata=metadata)


T = TypeVar("T")


def _check_number(source: str, key: str, value: object, fs: FieldSpec, integer: bool) -> float:
    if isinstance(value, str) and not integer:
        # PyYAML (YAML 1.1) reads `1.5e9` as a string; users mean the number.
        with contextlib.suppress(ValueError):
            value = float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(source, key, value, f"must be {kind}; {fs.allowed()}")
    if integer and not isinstance(value, int):
        raise ConfigError(source, key, value, f"must be an integer; {fs.allowed()}")
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(source, key, value, f"must be finite; {fs.allowed()}")
    too_low = fs.min is not None and (
        number <= fs.min if fs.min_exclusive else number < fs.min
    )
    too_high = fs.max is not None and number > fs.max
    if too_low or too_high:
        raise ConfigError(source, key, value, f"out of range; allowed {fs.allowed()}")
    return number


def _convert(source: str, key: str, value: object, hint: Any, fs: FieldSpec) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, Mapping):
            raise ConfigError(source, key, value, "must be a mapping")
        # A section whose keys depend on one of its values (a drive's on its `protocol`)
        # loads itself, with this loader's checks and errors.
        loader = getattr(hint, "from_config_mapping", None)
        if loader is not None:
            return loader(value, source=source, prefix=f"{key}.")
        return load_section(hint, value, source=source, prefix=f"{key}.")
    if origin in (types.UnionType, typing.Union):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _convert(source, key, value, options[0], fs)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(source, key, value, "must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
        else:
            item_types = list(args)
            if len(value) != len(item_types):
                raise ConfigError(source, key, value, f"must be a list of {len(item_types)}")
        return tuple(
            _convert(source, f"{key}[{i}]", item, item_type, fs)
            for i, (item, item_type) in enumerate(zip(value, item_types, strict=True))
        )
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, value, "must be true or false")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, value, fs.allowed() if fs.choices else "a string")
        if fs.choices is not None and value not in fs.choices:
            raise ConfigError(source, key, value, fs.allowed())
        return value
    if hint is int:
        return int(_check_number(source, key, value, fs, integer=True))
    if hint is float:
        return _check_number(source, key, value, fs, integer=False)
    raise TypeError(f"unsupported schema type {hint!r} for {key}")


def load_section(
    cls: type[T], data: Mapping[str, Any], *, source: str = "<config>", prefix: str = ""
) -> T:
    """Check `data` against the dataclass schema `cls` and build the frozen instance.

    Unknown keys are errors (a typo must not silently fall back to a default). After the
    fields are built, a `validate(self) -> list[tuple[key, value, allowed]]` method on the
    class, if present, reports cross-field inconsistencies.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(source, prefix.rstrip(".") or "<top>", data, "must be a mapping")
    assert dataclasses.is_dataclass(cls)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(
                source, f"{prefix}{key}", data[key], f"unknown key; known keys: {known}"
            )
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        fs = field.metadata.get("spec", FieldSpec())
        key = f"{prefix}{name}"
        if name in data:
            kwargs[name] = _convert(source, key, data[name], hints[name], fs)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(source, key, None, f"required key is missing; {fs.allowed()}")
    instance = cls(**kwargs)
    validate = getattr(instance, "validate", None)
    if validate is not None:
        for bad_key, bad_value, allowed in validate():
            raise ConfigError(source, f"{prefix}{bad_key}", bad_value, allowed)
    return instance


def load_yaml(cls: type[T], path: str | Path) -> T:
    """Read one YAML file and load it as the schema `cls` (the one config loader)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(source, "<file>", source, f"cannot be read ({err.strerror})") from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(source, "<file>", source, f"is not valid YAML ({err})") from err
    if data is None:
        data = {}
    return load_section(cls, data, source=source)


def describe_schema(cls: type[Any], prefix: str = "") -> list[str]:
    """One line per field: key, type, default, unit, range, description (for docs)."""
    lines: list[str] = []
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        fs = field.metadata.get("spec", FieldSpec())
        hint = hints[field.name]
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            lines.extend(describe_schema(hint, prefix=f"{prefix}{field.name}."))
            continue
        default = "required" if field.default is dataclasses.MISSING else repr(field.default)
        lines.append(f"{prefix}{field.name}: {default}; {fs.allowed()}. {fs.doc}")
    return lines
