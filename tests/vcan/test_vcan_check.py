"""`wirearm check` and `wirearm sim` as separate processes on vcan0: the pre-flight of an idle
simulated rig over the kernel's CAN stack, with the probe (ready, exit 0), and of a bus with
nobody on it (not ready, exit 1, every configured device named missing).

Timing is relaxed for emulated guests (tests/vcan/closed_loop.py: 1 s freshness windows, the
plant's frames at 50 Hz); what is asserted is what the processes report, never how fast.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from tests.vcan.closed_loop import (
    STARTUP_S,
    Child,
    LoopConfigs,
    exact_filters,
    start_plant,
    write_loop_configs,
)
from tests.vcan.conftest import BusFactory
from tests.vcan.helpers import recv_all
from tests.vcan.processes import ProcessGroup

LISTEN_S = "3"
DEVICES = {"drive1", "drive2", "loadcell1", "loadcell2"}


def run_check(processes: ProcessGroup, configs: LoopConfigs,
              *extra: str) -> tuple[int, dict[str, Any]]:
    """`wirearm check --json` as its own process; its exit code and its report."""
    proc = processes.start([sys.executable, "-m", "firmware_host.cli", "check",
                            "--bus-config", str(configs.bus),
                            "--control-config", str(configs.control),
                            "--listen", LISTEN_S, "--json", *extra])
    out, err = proc.communicate(timeout=STARTUP_S)
    lines = out.strip().splitlines()
    assert lines, f"no JSON report on stdout; stderr:\n{err}"
    report: dict[str, Any] = json.loads(lines[-1])
    return proc.returncode, report


def test_check_finds_the_simulated_rig_ready(
    processes: ProcessGroup, open_bus: BusFactory, tmp_path: Path, vcan0: str
) -> None:
    configs = write_loop_configs(tmp_path, vcan0)
    ids = configs.frame_ids()
    watch = open_bus(can_filters=exact_filters(ids.drive_status))
    plant: Child = start_plant(processes, configs, vcan0, tmp_path)
    assert recv_all(watch, count=1, timeout=STARTUP_S), plant.describe()

    code, report = run_check(processes, configs, "--probe")
    errors = [f for f in report["findings"] if f["severity"] == "error"]
    assert (code, report["verdict"], errors) == (0, "ready", []), plant.describe()
    present = {f["device"] for f in report["findings"] if f["code"] == "device-present"}
    assert present == DEVICES
    assert report["interface"]["link"]["name"] == vcan0
    assert "interface-virtual" in {f["code"] for f in report["findings"]}
    heard = {n["id"] for n in report["nodes"] if n["count"] > 0}
    assert {f"0x{i:03X}" for i in (*ids.drive_status, *ids.tension)} <= heard
    # The probe's DISABLE commands crossed to the plant process and were answered.
    answered = {f["device"] for f in report["findings"] if f["code"] == "reply-latency"}
    assert (report["probed"], answered) == (True, {"drive1", "drive2"})
    assert plant.running(), plant.describe()


def test_check_names_every_device_missing_on_an_empty_bus(
    processes: ProcessGroup, tmp_path: Path, vcan0: str
) -> None:
    configs = write_loop_configs(tmp_path, vcan0)
    code, report = run_check(processes, configs)
    assert (code, report["verdict"]) == (1, "not_ready")
    missing = {f["device"] for f in report["findings"] if f["code"] == "device-missing"}
    assert missing == DEVICES
    assert "no-traffic" in {f["code"] for f in report["findings"]}
