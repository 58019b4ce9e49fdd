"""`wirearm check` as a command: on the virtual bus against the simulated plant running in a
thread (real time, so only what a noisy machine cannot change is asserted), and the exit codes
when it cannot look."""

from __future__ import annotations

import dataclasses
import json
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from drivers.bus import open_bus
from drivers.config import InterfaceConfig, load_bus_config
from firmware_host.cli import main
from sim.config import load_sim_config
from sim.faults import parse_fault
from sim.plant import Plant
from sim.realtime import run_realtime

pytestmark = pytest.mark.slow  # the check command against a running plant

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def bus_yaml(folder: Path, channel: str) -> Path:
    data = yaml.safe_load((CONFIGS / "bus.yaml").read_text(encoding="utf-8"))
    data["bus"].update(interface="virtual", channel=channel)
    path = folder / "bus.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.fixture
def plant_on(request: pytest.FixtureRequest) -> Iterator[tuple[str, Plant]]:
    """A plant on a fresh virtual channel, in real time in a thread, until the test ends.
    Low frame rates: the check and the plant share one interpreter on a shared machine."""
    faults = [parse_fault(text) for text in getattr(request, "param", ())]
    channel = f"check-{uuid.uuid4().hex[:8]}"
    config = load_sim_config(CONFIGS / "sim.yaml")
    config = dataclasses.replace(
        config, truth_rate_hz=0.0, step_period_s=0.004,
        drives=dataclasses.replace(config.drives, status_rate_hz=250.0),
        load_cells=dataclasses.replace(config.load_cells, frame_rate_hz=250.0))
    bus_config = load_bus_config(CONFIGS / "bus.yaml")
    plant = Plant(config, bus_config, faults=faults)
    stop = threading.Event()
    with open_bus(InterfaceConfig(channel=channel)) as bus:
        thread = threading.Thread(target=run_realtime, args=(plant, bus), kwargs={"stop": stop})
        thread.start()
        try:
            yield channel, plant
        finally:
            stop.set()
            thread.join(timeout=30)


def run_check(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, object]]:
    code = main(["check", *args, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1]) if out else {}


@pytest.mark.parametrize("probe", [(), ("--probe",)])
def test_check_reports_the_running_plant_ready(plant_on, tmp_path, capsys, probe):
    channel, plant = plant_on
    code, report = run_check(capsys, "--bus-config", str(bus_yaml(tmp_path, channel)),
                             "--listen", "1.0", *probe)
    findings = report["findings"]
    assert isinstance(findings, list)
    errors = [f for f in findings if f["severity"] == "error"]
    assert (code, report["verdict"], errors) == (0, "ready", [])
    present = {f["device"] for f in findings if f["code"] == "device-present"}
    assert present == {"drive1", "drive2", "loadcell1", "loadcell2"}
    if probe:  # the DISABLE commands reached both drives and were answered
        assert report["probed"] is True
        assert all(d.commands_accepted >= 1 for d in plant.drives)
        answered = {f["device"] for f in findings if f["code"] == "reply-latency"}
        assert answered == {"drive1", "drive2"}


@pytest.mark.parametrize("plant_on", [("motor-fault@0:device=2",)], indirect=True)
def test_check_exits_1_on_a_faulted_drive(plant_on, tmp_path, capsys):
    channel, _ = plant_on
    code, report = run_check(capsys, "--bus-config", str(bus_yaml(tmp_path, channel)),
                             "--listen", "1.0")
    findings = report["findings"]
    assert isinstance(findings, list)
    faults = [f for f in findings if f["code"] == "drive-fault"]
    assert (code, report["verdict"]) == (1, "not_ready")
    assert [f["device"] for f in faults] == ["drive2"]
    assert "OVERCURRENT" in faults[0]["message"] and faults[0]["advice"]


def test_check_exits_2_when_the_interface_does_not_exist(capsys):
    code, report = run_check(capsys, "--bus", "socketcan", "--channel", "wanope9",
                             "--listen", "0.1")
    assert (code, report["verdict"], report["exit_code"]) == (2, "could_not_look", 2)
    findings = report["findings"]
    assert isinstance(findings, list)
    assert [f["code"] for f in findings] == ["interface-missing"]


def test_check_refuses_a_bad_listen_window(capsys):
    assert main(["check", "--listen", "0"]) == 2
    assert "--listen" in capsys.readouterr().err
