"""Documented command-line features that had no test: `wirearm plot` (older logs too), the
demo's `--inject` keys, `--drive`, `plot_path`, and `wirearm run --json` with `wirearm sim` on
the virtual bus (the vcan tier runs them as processes on a kernel bus; this runs them anywhere).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import struct
import threading
import uuid
from pathlib import Path

import numpy as np
import pytest

from firmware_host.cli import main
from firmware_host.core.state_machine import State
from firmware_host.core.telemetry import COLUMNS, read_telemetry

pytestmark = pytest.mark.slow  # whole CLI runs (demo, run + sim, plot)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# The first published log format: every column up to missed_deadlines, no tip estimate.
FIRST_COLUMNS = COLUMNS[:COLUMNS.index("missed_deadlines") + 1]


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    return status, out.getvalue(), err.getvalue()


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG's IHDR chunk; fails on anything that is not a PNG."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR", f"{path} is not a PNG"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def _write_log(path: Path, columns: tuple[str, ...], rows: int = 400,
               late: bool = True) -> Path:
    """A plausible telemetry log: tensions around 2 N, a tip moving, some late cycles."""
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for k in range(rows):
            t = 0.002 * k
            values: dict[str, float | str] = {name: 0.0 for name in columns}
            values.update({
                "time_s": t, "lateness_s": (1e-5 * (k % 7)) if late else 0.0,
                "compute_s": 2e-4, "state": "RUN" if k > 50 else "PRETENSION",
                "target_tip_angle_rad": 0.3 * math.sin(t),
                "model_tip_angle_rad": 0.29 * math.sin(t),
                "truth_tip_angle_rad": 0.31 * math.sin(t),
                "estimated_tip_angle_rad": 0.28 * math.sin(t),
                "desired_tension1_n": 2.0 + 0.2 * math.sin(t), "measured_tension1_n": 2.01,
                "desired_tension2_n": 2.0, "measured_tension2_n": 1.99,
                "pulley_command1_rad": 0.1 * t, "pulley_position1_rad": 0.1 * t - 1e-3,
                "missed_deadlines": k // 100,
            })
            writer.writerow([values[name] for name in columns])
    return path


# -- wirearm plot -------------------------------------------------------------------------------
def test_plot_draws_a_current_log_next_to_it(tmp_path: Path) -> None:
    log = _write_log(tmp_path / "run.csv", COLUMNS)
    status, out, _ = _cli(["plot", str(log)])
    png = tmp_path / "run.png"
    assert status == 0 and out.strip() == str(png)
    assert png_size(png) == (1200, 800)


def test_plot_still_draws_a_log_written_before_the_tip_estimate_column(tmp_path: Path) -> None:
    assert "estimated_tip_angle_rad" not in FIRST_COLUMNS
    old = _write_log(tmp_path / "old.csv", FIRST_COLUMNS)
    new = _write_log(tmp_path / "new.csv", COLUMNS)
    status, _, err = _cli(["plot", str(old), "--out", str(tmp_path / "old.png")])
    assert status == 0, err
    assert _cli(["plot", str(new), "--out", str(tmp_path / "new.png")])[0] == 0
    assert png_size(tmp_path / "old.png") == (1200, 800)
    # The same data: the only difference the figure may show is the estimate's line.
    import matplotlib.image

    old_pixels = matplotlib.image.imread(tmp_path / "old.png")
    new_pixels = matplotlib.image.imread(tmp_path / "new.png")
    assert old_pixels.shape == new_pixels.shape
    assert not np.array_equal(old_pixels, new_pixels)


def test_plot_of_a_lock_step_log_with_no_late_cycle(tmp_path: Path) -> None:
    log = _write_log(tmp_path / "lockstep.csv", COLUMNS, late=False)
    assert _cli(["plot", str(log)])[0] == 0
    assert png_size(tmp_path / "lockstep.png") == (1200, 800)


def test_plot_refuses_a_missing_log_and_a_csv_that_is_no_telemetry(tmp_path: Path) -> None:
    status, _, err = _cli(["plot", str(tmp_path / "absent.csv")])
    assert status == 2 and "no telemetry log at" in err
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n", encoding="utf-8")
    status, _, err = _cli(["plot", str(other)])
    assert status == 2 and "not a wirearm telemetry CSV" in err
    assert not other.with_suffix(".png").exists()


# -- wirearm demo: --inject, --drive, the plot -----------------------------------------------------
def _demo(out_dir: Path, *extra: str) -> dict[str, object]:
    status, out, err = _cli(["demo", "--lockstep", "--json", "--out", str(out_dir), *extra])
    assert status == 0, err
    assert out.count("\n") == 1
    summary: dict[str, object] = json.loads(out)
    return summary


@pytest.fixture(scope="module")
def injected_cia402_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, object],
                                                                           Path]:
    """One lock-step demo on CiA 402 drives with a silent load cell at 3 s, plot on."""
    out_dir = tmp_path_factory.mktemp("demo-inject")
    summary = _demo(out_dir, "--duration", "3.5", "--drive", "cia402",
                    "--inject", "loadcell-silent@3")
    return summary, out_dir


@pytest.mark.slow
def test_demo_inject_reports_the_fault_and_its_detection_time(
        injected_cia402_run: tuple[dict[str, object], Path]) -> None:
    summary, _ = injected_cia402_run
    assert summary["fault_injected"] == ["loadcell-silent@3"]
    assert summary["fault_reason"] == "LOADCELL_STALE" and summary["final_state"] == "FAULT"
    detected = summary["fault_detected_after_ms"]
    # docs/controller.md: LOADCELL_STALE within tension_stale_after_s (20 ms) + 2 periods.
    assert isinstance(detected, float) and 0.0 < detected <= 24.0 + 1e-9
    fault_time = summary["fault_time_s"]
    assert isinstance(fault_time, float)
    assert fault_time == pytest.approx(3.0 + detected / 1e3, abs=1e-9)


@pytest.mark.slow
def test_demo_drive_cia402_runs_the_loop_on_that_protocol(
        injected_cia402_run: tuple[dict[str, object], Path]) -> None:
    summary, _ = injected_cia402_run
    assert summary["drive"] == "cia402"
    run_cycles = summary["run_cycles"]
    assert isinstance(run_cycles, int) and run_cycles > 0  # reached RUN before the fault


@pytest.mark.slow
def test_demo_writes_demo_png_and_reports_its_path(
        injected_cia402_run: tuple[dict[str, object], Path]) -> None:
    summary, out_dir = injected_cia402_run
    assert summary["plot_path"] == str(out_dir / "demo.png")
    assert png_size(out_dir / "demo.png") == (1200, 800)
    log = read_telemetry(out_dir / "telemetry.csv")
    assert len(log["time_s"]) == summary["cycles"]
    assert log["state"][-1] == float(State.FAULT)


@pytest.mark.slow
def test_demo_drive_odrive_reaches_run_without_fault_keys(tmp_path: Path) -> None:
    summary = _demo(tmp_path, "--duration", "3", "--drive", "odrive", "--no-plot")
    assert summary["drive"] == "odrive" and summary["final_state"] == "RUN"
    assert summary["fault_reason"] is None
    assert "fault_injected" not in summary and "fault_detected_after_ms" not in summary
    assert "plot_path" not in summary and not (tmp_path / "demo.png").exists()


def test_demo_refuses_an_unknown_fault_before_running(tmp_path: Path) -> None:
    status, out, err = _cli(["demo", "--lockstep", "--json", "--out", str(tmp_path),
                             "--inject", "wire-snap@3"])
    assert status == 2 and out == ""
    assert "--inject wire-snap@3" in err and "unknown fault" in err


# -- wirearm run --json against wirearm sim, both on one virtual bus -------------------------------
RUN_KEYS = {"cycles", "missed_deadlines", "final_state", "fault_reason", "telemetry_path",
            "telemetry_dropped", "rejections",
            *(f"{name}_{stat}_us" for name in ("lateness", "compute")
              for stat in ("median", "p99", "max"))}
REJECTION_SOURCES = {"bus.rx", "bus.tx", "drive1", "drive2", "loadcell1", "loadcell2",
                     "operator"}


@pytest.mark.slow
def test_run_json_against_sim_on_the_virtual_bus(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """`wirearm sim` in a thread, `wirearm run --json` in this one (it installs signal
    handlers, which only the main thread may). Real time on a shared machine: the test checks
    what happened, never how fast."""
    channel = f"cli-{uuid.uuid4().hex[:8]}"
    bus = ["--bus", "virtual", "--channel", channel]
    sim_status: list[int] = []
    sim = threading.Thread(target=lambda: sim_status.append(main(
        ["sim", *bus, "--duration", "4", "--status-interval", "0"])))
    sim.start()
    try:
        log = tmp_path / "run.csv"
        status = main(["run", *bus, "--duration", "3", "--json", "--log", str(log)])
    finally:
        sim.join(timeout=30.0)
    assert status == 0 and sim_status == [0]
    lines = capsys.readouterr().out.splitlines()
    summary = json.loads(next(line for line in lines if line.startswith("{")))
    assert set(summary) >= RUN_KEYS, RUN_KEYS - set(summary)
    assert set(summary["rejections"]) == REJECTION_SOURCES
    assert summary["telemetry_path"] == str(log)
    cycles, dropped = summary["cycles"], summary["telemetry_dropped"]
    assert isinstance(cycles, int) and cycles > 0
    states = read_telemetry(log)["state"]
    assert len(states) == cycles - dropped  # one row per cycle run, none lost unreported
    # The controller heard the plant: it left WAIT_DEVICES (how far it got is the machine's
    # business: a stall of this VM can fault a real-time run).
    assert float(State.PRETENSION) in states
    assert summary["final_state"] not in ("STARTUP", "WAIT_DEVICES")
    sim_line = next(line for line in lines if line.startswith("wirearm sim:"))
    frames_in = int(sim_line.split(" frames in")[0].rsplit(" ", 1)[1])
    assert frames_in > 0  # and the plant heard the controller
