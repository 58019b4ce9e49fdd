"""docs/foxglove-layout.json: every panel placed, every path names a published topic and a
field of its schema, the Teleop panel publishes where remote jog listens, within the limits."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from controller.config.paths import shipped_root
from controller.control_config import load_control_config
from firmware_host.apps.foxglove import channels as fc

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"
SCHEMAS = {fc.TENSION_TOPIC: fc.TENSION_SCHEMA, fc.PULLEY_TOPIC: fc.PULLEY_SCHEMA,
           fc.TIP_TOPIC: fc.TIP_SCHEMA, fc.STATE_TOPIC: fc.STATE_SCHEMA,
           fc.CYCLE_TOPIC: fc.CYCLE_SCHEMA, fc.JOINTS_TOPIC: fc.JOINTS_SCHEMA,
           fc.REMOTE_JOG_TOPIC: fc.REMOTE_JOG_SCHEMA}
PUBLISHED = {*SCHEMAS, fc.SCENE_TOPIC, fc.TRANSFORMS_TOPIC, fc.LOG_TOPIC}


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _paths(config: dict[str, Any]) -> list[str]:
    found = [entry["value"] for entry in config.get("paths", [])]
    found += [config[key] for key in ("path", "topicPath") if key in config]
    return found


def test_the_layout_places_every_panel_and_names_only_published_fields() -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    kinds = {panel_id.split("!")[0] for panel_id in panels}
    assert {"3D", "Plot", "Indicator", "Teleop"} <= kinds
    for panel_id, config in panels.items():
        for path in _paths(config):
            topic, _, field = path.partition(".")
            assert topic in SCHEMAS, (panel_id, path)
            if field:
                name = re.sub(r"\[\d+\]$", "", field)
                assert name in SCHEMAS[topic]["properties"], (panel_id, path)
    three_d = panels["3D!arm"]
    assert set(three_d["topics"]) <= PUBLISHED and fc.SCENE_TOPIC in three_d["topics"]
    assert panels["Log!log"]["topicToRender"] == fc.LOG_TOPIC
    rules = {rule["rawValue"] for rule in panels["Indicator!state"]["rules"]}
    assert {"RUN", "FAULT", "ESTOP", "PRETENSION"} <= rules


def test_the_teleop_panel_jogs_within_the_limits() -> None:
    teleop = json.loads(LAYOUT.read_text(encoding="utf-8"))["configById"]["Teleop!jog"]
    control = load_control_config(shipped_root() / "configs" / "control.yaml")
    assert teleop["topic"] == fc.TELEOP_TOPIC
    # Published while held, faster than the deadman's 80 ms: at least every 50 ms.
    assert teleop["publishRate"] >= 20
    buttons = [teleop[key] for key in ("upButton", "downButton", "leftButton", "rightButton")]
    assert all(button["field"] == "angular-z" for button in buttons)
    values = [button["value"] for button in buttons]
    assert max(values) > 0 > min(values)
    assert all(abs(value) <= control.jog_max_rate_rad_s for value in values)
