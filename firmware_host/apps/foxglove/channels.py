"""The telemetry's channels for MCAP files and the Foxglove live view: topics, JSON schemas
and the JSON messages built from one telemetry record. Pure (no foxglove import).

The per-cycle record travels on `CYCLE_TOPIC` with the CSV's columns as its fields (NaN as
null: JSON has no NaN). The plot channels regroup the same numbers as two-element arrays, so
one Plot series path (`/wirearm/tension.measured_n[0]`) names one wire. Topics and fields are
a public format, documented in docs/telemetry.md.
"""

from __future__ import annotations

import json
import math
from typing import Any

from firmware_host.core.state_machine import FaultReason
from firmware_host.core.telemetry import COLUMNS, Record

CYCLE_TOPIC = "/wirearm/cycle"
TENSION_TOPIC = "/wirearm/tension"
PULLEY_TOPIC = "/wirearm/pulley"
TIP_TOPIC = "/wirearm/tip"
STATE_TOPIC = "/wirearm/state"
JOINTS_TOPIC = "/wirearm/joints"
SCENE_TOPIC = "/wirearm/arm"
TRANSFORMS_TOPIC = "/tf"
LOG_TOPIC = "/wirearm/log"
REMOTE_JOG_TOPIC = "/wirearm/remote_jog"  # the server's report on remote jogging
TELEOP_TOPIC = "/wirearm/teleop"           # what Foxglove's Teleop panel publishes on
TRUTH_TOPIC = "/wirearm/truth"             # `wirearm sim` only: the simulated plant's truth

_INTEGER_COLUMNS = frozenset({"fault_code", "missed_deadlines"})
_INDEX = {name: index for index, name in enumerate(COLUMNS)}


def _column_schema(name: str) -> dict[str, Any]:
    if name == "state":
        return {"type": "string", "description": "executive state (State name)"}
    if name in _INTEGER_COLUMNS:
        return {"type": "integer"}
    return {"type": ["number", "null"], "description": "null where the CSV has NaN"}


def _object_schema(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"$schema": "http://json-schema.org/draft-07/schema#", "title": title,
            "type": "object", "properties": properties, "required": list(properties)}


def _pair(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 2,
            "maxItems": 2, "description": description}


_NUMBER: dict[str, Any] = {"type": ["number", "null"]}

CYCLE_SCHEMA = _object_schema("wirearm.CycleRecord",
                              {name: _column_schema(name) for name in COLUMNS})
TENSION_SCHEMA = _object_schema("wirearm.Tensions", {
    "time_s": {"type": "number"},
    "desired_n": _pair("desired tension of wire 1 (upper), wire 2 (lower), N"),
    "measured_n": _pair("load-cell tensions, N"),
})
PULLEY_SCHEMA = _object_schema("wirearm.Pulleys", {
    "time_s": {"type": "number"},
    "command_rad": _pair("pulley commands, rad"),
    "position_rad": _pair("measured pulley angles, rad"),
    "feedforward_rad": _pair("feedforward part of the command, rad"),
    "correction_rad": _pair("tension feedback part of the command, rad"),
})
TIP_SCHEMA = _object_schema("wirearm.TipAngle", {
    "time_s": {"type": "number"},
    "target_rad": _NUMBER, "model_rad": _NUMBER, "estimate_rad": _NUMBER,
    "truth_rad": {**_NUMBER, "description": "simulated truth (null on real hardware)"},
})
STATE_SCHEMA = _object_schema("wirearm.State", {
    "time_s": {"type": "number"}, "state": {"type": "string"},
    "fault": {"type": "string", "description": "FaultReason name"},
    "fault_code": {"type": "integer"},
})
JOINTS_SCHEMA = _object_schema("wirearm.JointAngles", {
    "time_s": {"type": "number"},
    "joint_angle_rad": {"type": "array", "items": {"type": "number"},
                        "description": "theta_1..theta_N, rad (shared/model-notes.md)"},
    "tip_angle_rad": {"type": "number"},
    "tension_n": _pair("the tensions the shape was solved for, N"),
    "source": {"type": "string"},
})
REMOTE_JOG_SCHEMA = _object_schema("wirearm.RemoteJog", {
    "time_s": {"type": "number"}, "allowed": {"type": "boolean"},
    "active": {"type": "boolean"}, "rate_rad_s": {"type": "number"},
    "accepted": {"type": "integer"}, "refused": {"type": "integer"},
    "sessions": {"type": "integer"},
    "rejected": {"type": "object", "additionalProperties": {"type": "integer"}},
})

_VECTOR: dict[str, Any] = {"type": "array", "items": {"type": "number"}}
TRUTH_SCHEMA = _object_schema("wirearm.PlantTruth", {
    "time_s": {"type": "number"}, "tip_angle_rad": {"type": "number"},
    "tip_x_m": {"type": "number"}, "tip_y_m": {"type": "number"},
    "joint_angle_rad": _VECTOR, "arm_tension_n": _VECTOR, "cell_tension_n": _VECTOR,
    "pulley_rad": _VECTOR,
})


def json_value(value: float | int | str) -> float | int | str | None:
    """A record value as JSON allows it: NaN and infinities become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def encode(message: dict[str, Any]) -> bytes:
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def cycle_message(record: Record) -> dict[str, Any]:
    """The record as the `CYCLE_TOPIC` message (the CSV row, NaN as null)."""
    return {name: json_value(value) for name, value in zip(COLUMNS, record, strict=True)}


# One %-format for the whole row: every cycle, so one C-level call instead of a dict and the
# json encoder (measured 40 % faster). %r of a float is its shortest round-trip repr, as JSON
# wants; NaN and infinities print as nan/inf and are turned into null after a ':'.
_CYCLE_TEMPLATE = "{" + ",".join(
    f'"{name}":"%s"' if name == "state" else f'"{name}":%d' if name in _INTEGER_COLUMNS
    else f'"{name}":%r' for name in COLUMNS) + "}"


def encode_cycle(record: Record) -> bytes:
    """`encode(cycle_message(record))`, faster (state names are identifiers: no escaping)."""
    text = _CYCLE_TEMPLATE % record
    if "nan" in text or "inf" in text:
        text = text.replace(":nan", ":null").replace(":-inf", ":null").replace(":inf", ":null")
    return text.encode()


def _get(record: Record, name: str) -> float | None:
    value = record[_INDEX[name]]
    return None if not isinstance(value, float | int) or not math.isfinite(value) else (
        float(value))


def _pair_of(record: Record, first: str, second: str) -> list[float | None]:
    return [_get(record, first), _get(record, second)]


def tension_message(record: Record) -> dict[str, Any]:
    return {"time_s": record[0],
            "desired_n": _pair_of(record, "desired_tension1_n", "desired_tension2_n"),
            "measured_n": _pair_of(record, "measured_tension1_n", "measured_tension2_n")}


def pulley_message(record: Record) -> dict[str, Any]:
    return {"time_s": record[0],
            "command_rad": _pair_of(record, "pulley_command1_rad", "pulley_command2_rad"),
            "position_rad": _pair_of(record, "pulley_position1_rad", "pulley_position2_rad"),
            "feedforward_rad": _pair_of(record, "feedforward1_rad", "feedforward2_rad"),
            "correction_rad": _pair_of(record, "correction1_rad", "correction2_rad")}


def tip_message(record: Record) -> dict[str, Any]:
    return {"time_s": record[0], "target_rad": _get(record, "target_tip_angle_rad"),
            "model_rad": _get(record, "model_tip_angle_rad"),
            "estimate_rad": _get(record, "estimated_tip_angle_rad"),
            "truth_rad": _get(record, "truth_tip_angle_rad")}


def state_message(record: Record) -> dict[str, Any]:
    code = int(record[_INDEX["fault_code"]])
    return {"time_s": record[0], "state": str(record[_INDEX["state"]]),
            "fault": fault_name(code), "fault_code": code}


def fault_name(code: int) -> str:
    try:
        return FaultReason(code).name
    except ValueError:
        return f"UNKNOWN_{code}"


def measured_tensions(record: Record) -> tuple[float, float] | None:
    """Both load-cell tensions of the record, or None where either is missing."""
    first, second = _pair_of(record, "measured_tension1_n", "measured_tension2_n")
    return None if first is None or second is None else (first, second)


def record_state(record: Record) -> tuple[str, int]:
    """(state name, fault code) of a record."""
    return str(record[_INDEX["state"]]), int(record[_INDEX["fault_code"]])
