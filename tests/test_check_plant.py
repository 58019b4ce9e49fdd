"""`wirearm check` against the simulated plant: all good, each injectable fault, a missing
device, a wrong node id, a slow heartbeat, per drive protocol.

The plant is stepped by a small loop on its own clock and its frames are recorded with the
tick time as their receive time, so every period and gap is exact and nothing depends on the
machine's speed. The plant is idle, as a rig before `wirearm run`: nobody commands it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import pytest

from controller.config import load_arm_config
from controller.control_config import load_control_config
from drivers.config import BusConfig, DriveConfig, load_bus_config
from firmware_host.apps.preflight import Report, RigConfigs, Severity, Verdict, build_report
from firmware_host.apps.preflight.listen import (
    PROBE_COMMAND_PERIOD_S,
    PROBE_COMMANDS,
    disable_command,
    probe_cia402,
)
from sim.config import SimConfig, load_sim_config
from sim.faults import FaultKind, parse_fault
from sim.plant import Plant
from sim.protocols import StartupBus

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BUS = load_bus_config(CONFIGS / "bus.yaml")
LISTEN_FROM_S, LISTEN_TO_S = 0.1, 0.5  # after the drives' 50 ms power-up


def rig(bus: BusConfig = BUS) -> RigConfigs:
    return RigConfigs(bus, load_control_config(CONFIGS / "control.yaml"),
                      load_arm_config(CONFIGS / "arm.yaml"))


def drives(protocol: str, node_ids: tuple[int, int], **settings: object) -> BusConfig:
    configs = tuple(DriveConfig.of(n, protocol, **settings) for n in node_ids)
    return dataclasses.replace(BUS, drives=configs)  # type: ignore[arg-type]


def sim_config(**drive_settings: float) -> SimConfig:
    config = load_sim_config(CONFIGS / "sim.yaml")
    if drive_settings:
        config = dataclasses.replace(
            config, drives=dataclasses.replace(config.drives, **drive_settings))  # type: ignore[arg-type]
    return config


def record(plant: Plant, start_s: float = LISTEN_FROM_S,
           end_s: float = LISTEN_TO_S) -> list[tuple[float, can.Message]]:
    """Step the idle plant tick by tick to `end_s`; the frames from `start_s` on, stamped."""
    period_s = plant.config.step_period_s
    heard: list[tuple[float, can.Message]] = []
    tick = round(plant.time_s / period_s)
    while (tick + 1) * period_s <= end_s + 1e-9:
        tick += 1
        now_s = round(tick * period_s, 9)
        plant.step(now_s)
        heard.extend((now_s, frame) for frame in plant.outgoing(now_s) if now_s > start_s)
    return heard


def record_probed(plant: Plant, command_ids: dict[int, int],
                  ) -> tuple[list[tuple[float, can.Message]], dict[int, list[tuple[float, int]]]]:
    """`record`, with the probe's DISABLE commands handed to the plant every 20 ms."""
    heard: list[tuple[float, can.Message]] = []
    sent: dict[int, list[tuple[float, int]]] = {index: [] for index in command_ids}
    start_s = LISTEN_FROM_S
    for k in range(1, PROBE_COMMANDS + 1):
        at_s = round(LISTEN_FROM_S + k * PROBE_COMMAND_PERIOD_S, 9)
        heard.extend(record(plant, start_s, at_s))
        for index, command_id in command_ids.items():
            plant.handle(disable_command(command_id, k), at_s)
            sent[index].append((at_s, k))
        start_s = at_s
    heard.extend(record(plant, start_s, LISTEN_TO_S))
    return heard, sent


def check(plant_bus: BusConfig, check_bus: BusConfig | None = None, *faults: str,
          probe: bool = False, sim: SimConfig | None = None) -> Report:
    """Record an idle plant built on `plant_bus` and judge it against `check_bus`."""
    plant = Plant(sim or sim_config(), plant_bus, faults=[parse_fault(f) for f in faults])
    wanted = check_bus or plant_bus
    ours = {i: rig(wanted).ids.drive_command[i] for i, d in enumerate(wanted.drives)
            if d.protocol == "wirearm"}
    sent = None
    if probe and ours:
        heard, sent = record_probed(plant, ours)
    else:
        heard = record(plant)
    probes = None
    if probe:
        cia402 = [d.node_id for d in (check_bus or plant_bus).drives if d.protocol == "cia402"]
        with StartupBus(plant) as bus:
            probes, _ = probe_cia402(bus, cia402, timeout_s=0.02, clock=lambda: plant.time_s)
    return build_report(heard, LISTEN_FROM_S, LISTEN_TO_S, rig(wanted), probes=probes,
                        commands_sent=sent, interface="virtual", channel="test")


def errors(report: Report) -> dict[str, set[str]]:
    """device -> error codes."""
    found: dict[str, set[str]] = {}
    for finding in report.problems(Severity.ERROR):
        found.setdefault(finding.device, set()).add(finding.code)
    return found


def message(report: Report, device: str, code: str) -> str:
    return next(f.message for f in report.findings if (f.device, f.code) == (device, code))


# -- all good --
@pytest.mark.parametrize(("protocol", "nodes", "probe"), [
    ("wirearm", (1, 2), False), ("wirearm", (1, 2), True), ("odrive", (10, 11), False),
    ("cia402", (1, 2), True)])
def test_an_idle_plant_is_ready(protocol, nodes, probe):
    bus = drives(protocol, nodes)
    report = check(bus, probe=probe)
    assert errors(report) == {}
    assert report.verdict is Verdict.READY and report.to_json()["exit_code"] == 0
    present = {f.device for f in report.findings if f.code == "device-present"}
    assert present == {"drive1", "drive2", "loadcell1", "loadcell2"}
    # No pendant runs in this test: said, but not an error (the rig can run without jogging).
    assert ("pendant", "pendant-missing") in {(f.device, f.code) for f in report.findings}
    assert "simulated-plant" in report.codes()
    assert report.bus_load is not None and report.bus_load["measured_percent"] > 0


def test_cia402_identity_and_state_come_from_the_probe():
    report = check(drives("cia402", (1, 2)), probe=True)
    line = message(report, "drive1", "device-present")
    assert "device type 0x20192" in line and "product 0x402" in line  # the EDS's values


def test_a_silent_cia402_drive_is_unconfirmed_without_probe():
    report = check(drives("cia402", (1, 2)))
    assert errors(report) == {"drive1": {"device-unconfirmed"},
                              "drive2": {"device-unconfirmed"}}
    assert "--probe" in next(f.advice for f in report.findings if f.device == "drive1")


# -- each fault kind the plant can inject --
# What a listener can see of an idle plant: faults that need motion (a broken wire reads like a
# slack one, a stuck pulley like one at rest) or a round trip (a delay) are invisible to it.
VISIBLE = {
    "loadcell-silent": {"loadcell1": {"device-missing"}},
    "motor-fault": {"drive1": {"drive-fault"}},
    "bad-crc": {"loadcell1": {"bad-crc"}},
    "sensor-saturation": {"loadcell1": {"loadcell-saturated"}},
    "sensor-fault": {"loadcell1": {"loadcell-fault"}},
    "silent-bus": {"drive1": {"device-missing"}, "drive2": {"device-missing"},
                   "loadcell1": {"device-missing"}, "loadcell2": {"device-missing"}},
}
INVISIBLE_WHEN_IDLE = {"wire-break", "stuck-motor", "delay-frames"}


def test_every_fault_kind_is_classified():
    kinds = {kind.value for kind in FaultKind}
    assert kinds == set(VISIBLE) | INVISIBLE_WHEN_IDLE | {"drop-frames"}


def test_the_probe_times_the_drives_answer_to_a_command():
    report = check(BUS, probe=True)
    assert "median 1.0 ms" in message(report, "drive1", "reply-latency")
    # A constant delay is invisible to a listener, not to a round trip.
    delayed = check(BUS, None, "delay-frames@0:delay=0.03", probe=True)
    assert errors(delayed) == {"drive1": {"reply-latency"}, "drive2": {"reply-latency"}}


def test_a_drive_that_does_not_take_our_commands():
    plant_bus = dataclasses.replace(BUS, ids=dataclasses.replace(BUS.ids,
                                                                 drive_command_base=0x028))
    report = check(plant_bus, BUS, probe=True)
    assert errors(report) == {"drive1": {"commands-not-accepted"},
                              "drive2": {"commands-not-accepted"}}


@pytest.mark.parametrize("fault", sorted(VISIBLE))
def test_each_visible_fault_is_an_error_on_its_device(fault):
    report = check(BUS, None, f"{fault}@0")
    assert errors(report) == VISIBLE[fault]
    assert report.verdict is Verdict.NOT_READY


def test_a_motor_fault_is_decoded():
    report = check(BUS, None, "motor-fault@0:device=2")
    assert "OVERCURRENT" in message(report, "drive2", "drive-fault")


def test_a_cia402_motor_fault_is_read_by_sdo():
    report = check(drives("cia402", (1, 2)), None, "motor-fault@0", probe=True)
    assert errors(report) == {"drive1": {"drive-fault"}}
    assert "0x2310" in message(report, "drive1", "drive-fault")  # continuous over-current


def test_dropped_frames_are_counted_not_failed():
    report = check(BUS, None, "drop-frames@0:fraction=0.2")
    assert errors(report) == {}
    lost = {f.device for f in report.findings if f.code == "frames-lost"}
    assert lost == {"drive1", "drive2", "loadcell1", "loadcell2"}


@pytest.mark.parametrize("fault", sorted(INVISIBLE_WHEN_IDLE))
def test_faults_that_need_motion_are_not_seen_idle(fault):
    assert errors(check(BUS, None, f"{fault}@0")) == {}


# -- configuration against the rig --
def test_a_missing_drive_is_named():
    plant_bus = dataclasses.replace(BUS, drives=(DriveConfig(node_id=1), DriveConfig(node_id=2)))
    wanted = dataclasses.replace(BUS, drives=(DriveConfig(node_id=1), DriveConfig(node_id=4)))
    report = check(plant_bus, wanted)
    # node 2 sends on 0x052: with drive2 configured as node 4 that is its wrong node id
    assert errors(report) == {"drive2": {"wrong-node-id"}}
    assert "node 2" in message(report, "drive2", "wrong-node-id")


def test_a_wrong_load_cell_node_id():
    report = check(dataclasses.replace(BUS, load_cell_node_ids=(1, 3)), BUS)
    assert errors(report) == {"loadcell2": {"wrong-node-id"}}
    assert "0x043" in message(report, "loadcell2", "wrong-node-id")


def test_a_wrong_odrive_node_id():
    report = check(drives("odrive", (10, 13)), drives("odrive", (10, 11)))
    assert errors(report) == {"drive2": {"wrong-node-id"}}
    assert "node 13" in message(report, "drive2", "wrong-node-id")


def test_a_cia402_drive_at_another_node_does_not_answer_the_probe():
    report = check(drives("cia402", (1, 3)), drives("cia402", (1, 2)), probe=True)
    assert errors(report) == {"drive2": {"device-missing"}}


def test_an_odrive_at_its_factory_heartbeat_against_a_0_1_s_timeout():
    plant_bus = drives("odrive", (10, 11), heartbeat_period_s=0.1, heartbeat_timeout_s=0.2)
    wanted = drives("odrive", (10, 11), heartbeat_period_s=0.02, heartbeat_timeout_s=0.1)
    plant = Plant(sim_config(), plant_bus)
    heard = record(plant, 0.1, 1.0)  # long enough for several 100 ms heartbeats
    report = build_report(heard, 0.1, 1.0, rig(wanted), interface="virtual")
    assert errors(report) == {"drive1": {"heartbeat-period"}, "drive2": {"heartbeat-period"}}
    assert "100.0 ms" in message(report, "drive1", "heartbeat-period")


def test_two_odrive_axes_on_one_node_id_double_its_heartbeat():
    plant = Plant(sim_config(), drives("odrive", (10, 11)))
    heard = record(plant)
    node11 = [(t, msg) for t, msg in heard if msg.arbitration_id >> 5 == 11]
    # A second axis, also set to node 10, 10 ms out of phase with the first.
    twin = [(t + 0.01, can.Message(arbitration_id=msg.arbitration_id - (1 << 5),
                                   is_extended_id=False, data=msg.data)) for t, msg in node11]
    report = build_report(heard + twin, LISTEN_FROM_S, LISTEN_TO_S,
                          rig(drives("odrive", (10, 11))), interface="virtual")
    line = message(report, "drive1", "heartbeat-period")
    assert "two axes on one node id" in line and "10.0 ms" in line


def test_drive_status_slower_than_its_freshness_window():
    report = check(BUS, None, sim=sim_config(status_rate_hz=40.0))  # 25 ms > 20 ms
    assert errors(report) == {"drive1": {"frame-period"}, "drive2": {"frame-period"}}
