"""`wirearm demo --json`: the summary object other tools read (docs/controller.md), in lock-step."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import pytest

from firmware_host.cli import main
from firmware_host.core.telemetry import read_telemetry

pytestmark = pytest.mark.slow  # every test here is a lock-step demo run

LOCKSTEP_KEYS = {
    "mode", "duration_s", "cycles", "run_cycles", "missed_deadlines", "final_state",
    "tension_rms_error_n", "tip_angle_rms_error_rad", "tip_angle_max_error_rad",
    "tip_estimate_rms_error_rad", "tip_estimate_mean_error_rad", "max_tension_n",
    "telemetry_dropped", "telemetry_path", "drive", "fault_reason", "fault_time_s",
    "tension_chatter_n",
}


TENSION_RMS_BOUND_N = 0.3


def _demo(out_dir: Path, *extra: str) -> dict[str, object]:
    argv = ["demo", "--lockstep", "--json", "--no-plot", "--duration", "5",
            "--out", str(out_dir), *extra]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(argv) == 0
    out = stdout.getvalue()
    assert out.count("\n") == 1  # exactly one JSON object on stdout
    summary: dict[str, object] = json.loads(out)
    return summary


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """One default lock-step run (5 s of plant time, ~3 s here), shared by the tests that
    read it."""
    return _demo(tmp_path_factory.mktemp("demo"))


def test_lockstep_demo_json_has_the_documented_keys_and_runs(
        default_run: dict[str, object]) -> None:
    summary = default_run
    assert set(summary) >= LOCKSTEP_KEYS, LOCKSTEP_KEYS - set(summary)
    assert summary["mode"] == "lockstep" and summary["final_state"] == "RUN"
    assert summary["fault_reason"] is None and summary["missed_deadlines"] == 0
    run_cycles, cycles = summary["run_cycles"], summary["cycles"]
    assert isinstance(run_cycles, int) and isinstance(cycles, int) and 0 < run_cycles < cycles
    rms = summary["tension_rms_error_n"]
    # Feedback gives 0.01-0.03 N here, feedforward alone up to 0.58 N (the test below): the
    # bound fails a broken feedback and leaves room for a better controller.
    assert isinstance(rms, list) and len(rms) == 2
    assert all(0.0 < value < TENSION_RMS_BOUND_N for value in rms), rms
    assert Path(str(summary["telemetry_path"])).is_file()


def test_the_tip_estimate_is_logged_and_summarised(default_run: dict[str, object]) -> None:
    summary = default_run
    rms, mean = summary["tip_estimate_rms_error_rad"], summary["tip_estimate_mean_error_rad"]
    # The estimate is the outer loop's feedback: close to the plant's truth, but biased by
    # the pulley zero taken where the real arm sags (docs/controller.md).
    assert isinstance(rms, float) and isinstance(mean, float)
    assert 0.0 < rms < 0.15 and abs(mean) <= rms
    log = read_telemetry(summary["telemetry_path"])  # type: ignore[arg-type]
    estimate = [value for value in log["estimated_tip_angle_rad"] if math.isfinite(value)]
    assert len(estimate) >= int(summary["run_cycles"])  # type: ignore[call-overload]


def test_without_tip_feedback_there_is_no_estimate(tmp_path: Path) -> None:
    summary = _demo(tmp_path, "--no-feedback")
    assert summary["tip_estimate_rms_error_rad"] is None
    assert summary["final_state"] == "RUN"
    rms = summary["tension_rms_error_n"]
    assert isinstance(rms, list)
    assert max(rms) > TENSION_RMS_BOUND_N, rms  # what the bound above tells apart


def test_the_tension_chatter_is_summarised_per_wire(default_run: dict[str, object]) -> None:
    chatter = default_run["tension_chatter_n"]
    # The load cells' own noise is 0.01 N (configs/sim.yaml); the loop adds little to it.
    assert isinstance(chatter, list) and len(chatter) == 2
    assert all(isinstance(value, float) and 0.005 < value < 0.03 for value in chatter), chatter
