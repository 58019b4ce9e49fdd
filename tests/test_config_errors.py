"""Config errors name the file, the key, the VALUE and what is allowed (README, Configuration),
for each of the four configs, `configs/sim.yaml` included, and through the command line.

The expected value is written out as the user would recognise it (the YAML value, as Python
prints it), so a message that drops the value, or names a different one, fails.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from pathlib import Path

import pytest

from controller.config import ConfigError, load_arm_config
from controller.control_config import load_control_config
from drivers import load_bus_config
from firmware_host.cli import main
from sim.config import load_sim_config

Loader = Callable[[Path], object]

# (loader, YAML text, key, value as printed, a fragment of what is allowed)
CASES: list[tuple[Loader, str, str, str, str]] = [
    (load_arm_config, "link_count: 0\n", "link_count", "0", "[1, 64]"),
    (load_arm_config, "joint_gap_m: abc\n", "joint_gap_m", "'abc'", "must be a number"),
    (load_arm_config, "gravity_direction: [0.0, -2.0]\n", "gravity_direction", "(0.0, -2.0)",
     "unit vector"),
    (load_arm_config, "pretension_n: 25\n", "pretension_n", "25.0", "below max_tension_n"),
    (load_arm_config, "wire_model: rubber\n", "wire_model", "'rubber'", "'ideal', 'chord'"),
    (load_control_config, "loop_rate_hz: -5\n", "loop_rate_hz", "-5", "[10, 5000] Hz"),
    (load_control_config, "safe_action: panic\n", "safe_action", "'panic'",
     "'hold', 'pretension'"),
    (load_control_config, "min_tension_n: 20.0\n", "min_tension_n", "20.0",
     "below max_tension_n"),
    (load_bus_config, "drives:\n  - {node_id: 1, protocol: canfd}\n  - {node_id: 2}\n",
     "drives[0].protocol", "'canfd'", "'wirearm', 'cia402', 'odrive'"),
    (load_bus_config, "ids:\n  tension_base: 0x800\n", "ids.tension_base", "2048", "[0, 2047]"),
    # sim.yaml: nested sections, lists of sections, and its own cross-field checks
    (load_sim_config, "drives:\n  bandwidth_hz: 0\n", "drives.bandwidth_hz", "0",
     "[0.1, 5000] Hz"),
    (load_sim_config, "friction:\n  presliding_m: 0\n", "friction.presliding_m", "0",
     "(0, 0.01] m"),
    (load_sim_config, "load_cells:\n  offset_n: [0.0]\n", "load_cells.offset_n", "[0.0]",
     "list of 2"),
    (load_sim_config, "scenario:\n  tip_loads: [{at_s: 1, fey_n: -5000}]\n",
     "scenario.tip_loads[0].fey_n", "-5000", "[-1000, 1000] N"),
    (load_sim_config, "scenario:\n  faults: ['wire-snap@3']\n", "scenario.faults[0]",
     "'wire-snap@3'", "unknown fault 'wire-snap'"),
    (load_sim_config, "arm:\n  wire_model: ideal\n", "arm.wire_model", "'ideal'",
     "must use 'chord'"),
    (load_sim_config, "wires:\n  initial_tension_n: [1.0, 0.0]\n",
     "wires.initial_tension_n[0]", "1.0", "slack or taut"),
    (load_sim_config, "frobnicate: 1\n", "frobnicate", "1", "unknown key"),
]


@pytest.mark.parametrize(("loader", "text", "key", "value", "allowed"), CASES,
                         ids=[f"{case[0].__name__}-{case[2]}" for case in CASES])
def test_a_bad_value_is_named_with_its_file_key_and_value(
        tmp_path: Path, loader: Loader, text: str, key: str, value: str, allowed: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        loader(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: {key} = {value}: "), message
    assert allowed in message, message


def _cli(argv: list[str]) -> tuple[int, str]:
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        status = main(argv)
    return status, stderr.getvalue()


@pytest.mark.parametrize(("command", "option", "text", "expected"), [
    ("sim", "--config", "drives:\n  bandwidth_hz: 0\n", "drives.bandwidth_hz = 0: out of range"),
    ("demo", "--sim-config", "seed: -1\n", "seed = -1: out of range"),
    ("demo", "--control-config", "safe_action: panic\n", "safe_action = 'panic': one of"),
    ("run", "--config", "link_count: 0\n", "link_count = 0: out of range"),
    ("run", "--bus-config", "drives: []\n", "drives = []: must be a list of 2"),
])
def test_the_command_line_reports_a_bad_config_in_one_line_and_exits_2(
        tmp_path: Path, command: str, option: str, text: str, expected: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text, encoding="utf-8")
    extra = ["--bus", "virtual", "--duration", "1"] if command in ("run", "sim") else []
    status, stderr = _cli([command, option, str(path), *extra])
    assert status == 2
    assert stderr.startswith(f"wirearm {command}: error: {path}: {expected}"), stderr
    assert stderr.count("\n") == 1  # one line, no traceback
