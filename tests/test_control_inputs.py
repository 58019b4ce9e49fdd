"""The control law sees only what a real rig's sensors give: no truth, no plant config."""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

from controller.control_law import ControlInput, TensionController
from firmware_host.core.executive import Executive
from firmware_host.core.telemetry import COLUMNS, Record
from tests.loop_support import make_loop

CONTROLLER_DIR = Path(__file__).resolve().parent.parent / "controller"
SENSOR_FIELDS = {"mode", "target_tip_angle_rad", "tension_n", "tension_valid",
                 "pulley_angle_rad"}


def test_the_law_is_fed_load_cells_encoders_mode_and_target_only() -> None:
    assert {field.name for field in dataclasses.fields(ControlInput)} == SENSOR_FIELDS
    parameters = list(inspect.signature(TensionController.update).parameters)
    assert parameters == ["self", "inputs", "dt"]


def test_no_controller_module_imports_the_plant() -> None:
    for path in sorted(CONTROLLER_DIR.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(name == "sim" or name.startswith("sim.") for name in names), path
        assert "sim.yaml" not in path.read_text(encoding="utf-8"), path


class _Rows:
    """A telemetry sink that keeps its rows."""

    dropped = 0

    def __init__(self) -> None:
        self.rows: list[Record] = []

    def record(self, values: Record) -> None:
        self.rows.append(values)


def test_the_executive_has_no_truth_hook() -> None:
    assert "truth" not in " ".join(inspect.signature(Executive).parameters)


def test_a_poisoned_truth_join_changes_no_command() -> None:
    """The demo joins the plant's truth to the telemetry rows, after the executive: returning
    nonsense from it must leave every command, setpoint and estimate of a closed-loop run bit
    for bit the same, and show up in the truth column only."""
    script = "wait 1.6\njog 0.4 for 0.6\nwait 0.2"
    honest_rows, poisoned_rows = _Rows(), _Rows()
    honest = make_loop(script=script, telemetry=honest_rows)
    poisoned = make_loop(script=script, telemetry=poisoned_rows)
    assert poisoned.truth_telemetry is not None
    poisoned.truth_telemetry.truth = lambda: 1.0e6
    try:
        for _ in range(1200):  # 2.4 s: pretension, zero, the load observer and a jog
            first, _ = honest.step()
            second, _ = poisoned.step()
            assert first.output == second.output, first.time_s
        assert first.output is not None and first.output.estimated_tip_angle_rad == \
            second.output.estimated_tip_angle_rad  # type: ignore[union-attr]
    finally:
        honest.close()
        poisoned.close()
    truth = COLUMNS.index("truth_tip_angle_rad")
    assert {row[truth] for row in poisoned_rows.rows} == {1.0e6}
    assert all(abs(float(row[truth])) < 2.0 for row in honest_rows.rows)  # the plant's, in rad
    assert [row[:truth] + row[truth + 1:] for row in honest_rows.rows] == \
        [row[:truth] + row[truth + 1:] for row in poisoned_rows.rows]
