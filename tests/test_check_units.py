"""`wirearm check`'s pure parts on chosen frames and timestamps: timing windows, counters, two
senders on one id, readings, unexpected ids, the interface parser, SDO bytes, the JSON keys."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import pytest

from controller.config import load_arm_config
from controller.control_config import load_control_config
from drivers import wirearm_codec as codec
from drivers.config import FrameIds, load_bus_config
from drivers.wirearm_codec import (
    DriveFault,
    DriveState,
    DriveStatus,
    EStop,
    Heartbeat,
    Jog,
    Tension,
)
from drivers.wirearm_codec import TensionFlag as Flag
from firmware_host.apps.preflight import (
    Report,
    RigConfigs,
    Severity,
    Verdict,
    build_report,
)
from firmware_host.apps.preflight.interface import (
    _sysfs_link_state,
    link_findings,
    parse_ip_link,
)
from firmware_host.apps.preflight.sdo import (
    decode_upload_response,
    encode_upload_request,
)
from firmware_host.apps.preflight.unexpected import (
    who_might_send,
)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BUS = load_bus_config(CONFIGS / "bus.yaml")
IDS = FrameIds(BUS)
RIG = RigConfigs(BUS, load_control_config(CONFIGS / "control.yaml"),
                 load_arm_config(CONFIGS / "arm.yaml"))
WINDOW_S = 1.0
PERIOD_S = 0.002


def status(index: int, counter: int, state: DriveState = DriveState.DISABLED,
           faults: DriveFault = DriveFault.NONE, position_rad: float = 0.0) -> can.Message:
    return codec.encode_drive_status(IDS.drive_status[index], DriveStatus(
        position_rad, 0.0, state, faults, 0, counter % 16))


def tension(index: int, counter: int, tension_n: float = 0.02,
            flags: Flag = Flag.NONE) -> can.Message:
    return codec.encode_tension(IDS.tension[index], Tension(tension_n, flags, counter % 16))


def healthy(period_s: float = PERIOD_S, **override: object) -> list[tuple[float, can.Message]]:
    """Both drives and both cells every `period_s` for WINDOW_S, as an idle rig sends them;
    `override` replaces one stream by name (drive1, drive2, loadcell1, loadcell2)."""
    frames = []
    for k in range(round(WINDOW_S / period_s)):
        t = k * period_s
        streams = {"drive1": status(0, k), "drive2": status(1, k),
                   "loadcell1": tension(0, k), "loadcell2": tension(1, k)}
        for name, msg in streams.items():
            if name not in override:
                frames.append((t, msg))
    return frames


def report_of(frames: list[tuple[float, can.Message]], rig: RigConfigs = RIG) -> Report:
    return build_report(frames, 0.0, WINDOW_S, rig, interface="virtual")


def codes(report: Report, device: str, severity: Severity = Severity.ERROR) -> set[str]:
    return {f.code for f in report.findings if f.device == device and f.severity >= severity}


def test_a_healthy_rig_is_ready_and_its_json_has_the_documented_keys():
    report = report_of(healthy())
    assert report.verdict is Verdict.READY
    data = report.to_json()
    assert set(data) >= {"verdict", "exit_code", "findings", "nodes", "bus_load", "interface",
                         "listen_s", "probed", "counts"}
    assert (data["verdict"], data["exit_code"]) == ("ready", 0)
    assert set(data["findings"][0]) == {"severity", "code", "device", "message", "advice"}
    node = next(n for n in data["nodes"] if n["id"] == "0x051")
    assert (node["device"], node["count"], node["rate_hz"], node["period_s"]) == (
        "drive1", 500, 500.0, PERIOD_S)
    # 2 x 135 + 2 x 115 bits every 2 ms: 250 kbit/s, 25 % of 1 Mbit/s.
    assert data["bus_load"]["measured_percent"] == pytest.approx(25.0)
    assert data["bus_load"]["expected_percent"] == pytest.approx(39.1, abs=0.05)


def test_a_stream_slower_than_its_freshness_window_is_an_error():
    report = report_of(healthy(period_s=0.025))  # 25 ms against 20 ms
    assert codes(report, "drive1") == {"frame-period"}
    assert codes(report, "loadcell2") == {"frame-period"}


def test_one_long_gap_is_a_warning_and_a_silent_end_an_error():
    frames = [f for f in healthy() if not (f[1].arbitration_id == IDS.tension[0]
                                           and 0.4 < f[0] < 0.45)]
    assert codes(report_of(frames), "loadcell1", Severity.WARNING) == {"frame-gap",
                                                                       "frames-lost"}
    stopped = [f for f in healthy() if not (f[1].arbitration_id == IDS.drive_status[1]
                                            and f[0] > 0.6)]
    assert codes(report_of(stopped), "drive2") == {"stopped"}


def test_two_senders_on_one_id_interleave_their_counters():
    one = [(k * PERIOD_S, tension(0, k)) for k in range(500)]
    other = [(k * PERIOD_S + 0.001, tension(0, k + 7, 0.03)) for k in range(500)]
    report = report_of(healthy(loadcell1=None) + one + other)
    assert codes(report, "loadcell1") == {"duplicate-sender"}


def test_a_frozen_counter_is_a_hung_sender():
    frozen = [(k * PERIOD_S, tension(0, 5)) for k in range(500)]
    assert codes(report_of(healthy(loadcell1=None) + frozen), "loadcell1") == {"counter-frozen"}


def test_bad_crc_frames_are_named():
    corrupt = []
    for t, msg in (f for f in healthy() if f[1].arbitration_id == IDS.tension[1]):
        msg.data[-1] ^= 0x5A
        corrupt.append((t, msg))
    report = report_of(healthy(loadcell2=None) + corrupt)
    assert codes(report, "loadcell2") == {"bad-crc"}


@pytest.mark.parametrize(("tension_n", "expected", "severity"), [
    (0.3, set(), Severity.WARNING), (1.5, {"tension-offset"}, Severity.WARNING),
    (3.0, {"tension-offset"}, Severity.ERROR), (-7.0, {"tension-implausible"}, Severity.ERROR)])
def test_a_load_cell_far_from_zero_with_the_wires_slack(tension_n, expected, severity):
    cell = [(k * PERIOD_S, tension(1, k, tension_n)) for k in range(500)]
    report = report_of(healthy(loadcell2=None) + cell)
    assert codes(report, "loadcell2", severity) == expected


def test_a_drive_in_fault_beyond_its_travel_and_enabled():
    faulted = [(k * PERIOD_S, status(0, k, DriveState.FAULT,
                                     DriveFault.UNDERVOLTAGE | DriveFault.OVERTEMPERATURE))
               for k in range(500)]
    far = [(k * PERIOD_S, status(1, k, DriveState.ENABLED, position_rad=320.0))
           for k in range(500)]
    report = report_of(healthy(drive1=None, drive2=None) + faulted + far)
    assert codes(report, "drive1") == {"drive-fault"}
    line = next(f.message for f in report.findings if f.code == "drive-fault")
    assert "UNDERVOLTAGE" in line and "OVERTEMPERATURE" in line
    assert codes(report, "drive2") == {"drive-enabled", "position-limit"}


def test_the_pendant_jog_rate_against_the_deadman_window():
    def jog(period_s: float) -> list[tuple[float, can.Message]]:
        return [(k * period_s, codec.encode_jog(IDS.jog, Jog(0.0, False, k % 16)))
                for k in range(round(WINDOW_S / period_s))]

    assert codes(report_of(healthy() + jog(0.02)), "pendant", Severity.WARNING) == set()
    assert codes(report_of(healthy() + jog(0.1)), "pendant") == {"frame-period"}
    assert codes(report_of(healthy()), "pendant", Severity.WARNING) == {"pendant-missing"}


def test_a_pressed_estop_and_another_controller_are_errors():
    estop = (0.5, codec.encode_estop(IDS.estop, EStop(True, 3, 0)))
    beat = (0.2, codec.encode_heartbeat(IDS.heartbeat, Heartbeat(4, 0, 1234)))
    report = report_of([*healthy(), estop, beat])
    assert codes(report, "pendant") == {"estop-pressed"}
    assert codes(report, "controller") == {"controller-running"}
    assert "RUN" in next(f.message for f in report.findings if f.code == "controller-running")


def test_unexpected_ids_and_who_might_send_them():
    canopen = [(k * 0.1, can.Message(arbitration_id=0x705, is_extended_id=False, data=[0x7F]))
               for k in range(10)]
    odd = [(k * 0.01, can.Message(arbitration_id=0x3A1, is_extended_id=False, data=[1, 2]))
           for k in range(100)]
    report = report_of(healthy() + canopen + odd)
    assert report.verdict is Verdict.READY  # unknown ids are warnings
    assert codes(report, "0x705", Severity.WARNING) == {"unexpected-id"}
    assert "CANopen node 5 NMT heartbeat" in who_might_send(0x705, 1, RIG)
    assert "ODrive node 10 HEARTBEAT" in who_might_send(0x141, 8, RIG)
    assert who_might_send(0x3A1, 2, RIG).startswith("CANopen node 33 TPDO3")


def test_error_frames_name_their_class_and_nothing_heard_says_so():
    bus_off = can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8))
    report = report_of([*healthy(), (0.5, bus_off)])
    assert codes(report, "bus") == {"bus-off"}
    empty = report_of([])
    assert codes(empty, "bus") == {"no-traffic"}
    assert empty.verdict is Verdict.NOT_READY


# -- the interface ------------------------------------------------------------------------------
GS_USB = """\
4: can0: <NOARP,UP,LOWER_UP,ECHO> mtu 16 qdisc pfifo_fast state UP mode DEFAULT
    link/can  promiscuity 0 minmtu 0 maxmtu 0
    can state ERROR-PASSIVE (berr-counter tx 128 rx 0) restart-ms 0
          bitrate 500000 sample-point 0.875
          tq 125 prop-seg 6 phase-seg1 7 phase-seg2 2 sjw 1
          gs_usb: tseg1 1..16 tseg2 1..8 sjw 1..4 brp 1..1024 brp-inc 1
          clock 48000000
          re-started bus-errors arbit-lost error-warn error-pass bus-off
          0          12         0          1          1          2         numtxqueues 1
    RX: bytes  packets  errors  dropped overrun mcast
    160        20       12      3       0       0
    TX: bytes  packets  errors  dropped carrier collsns
    0          0        0       0       0       0
"""
VCAN = """\
7: vcan0: <NOARP,UP,LOWER_UP> mtu 72 qdisc noqueue state UNKNOWN mode DEFAULT
    link/can  promiscuity 0  allmulti 0 minmtu 0 maxmtu 0
    vcan numtxqueues 1 numrxqueues 1 gso_max_size 65536 gso_max_segs 65535
    RX:  bytes packets errors dropped  missed   mcast
             0       0      0       0       0       0
"""


def test_ip_link_output_of_a_real_adapter_is_parsed():
    link = parse_ip_link(GS_USB)
    assert link is not None
    assert (link.name, link.up, link.kind, link.can_state, link.bitrate) == (
        "can0", True, "can", "ERROR-PASSIVE", 500000)
    assert (link.tx_error_counter, link.rx_error_counter, link.restart_ms) == (128, 0, 0)
    assert link.can_stats["bus-off"] == 2 and link.rx_stats["dropped"] == 3
    findings, could_look = link_findings(link, configured_bitrate=1_000_000)
    assert could_look
    assert {f.code for f in findings if f.severity is Severity.ERROR} == {
        "error-passive", "bitrate-mismatch"}
    assert {f.code for f in findings if f.severity is Severity.WARNING} == {
        "no-restart", "error-history", "rx-dropped"}


def test_a_vcan_and_a_down_interface():
    vcan = parse_ip_link(VCAN)
    assert vcan is not None and (vcan.kind, vcan.bitrate, vcan.can_state) == ("vcan", None, None)
    assert vcan.rx_stats == {"bytes": 0, "packets": 0, "errors": 0, "dropped": 0, "missed": 0,
                             "mcast": 0}
    down = dataclasses.replace(vcan, up=False)
    report = build_report([], 0.0, 0.0, RIG, link=down, interface="socketcan", channel="vcan0")
    assert report.verdict is Verdict.COULD_NOT_LOOK and report.to_json()["exit_code"] == 2
    assert {f.code for f in report.findings} == {"interface-down"}
    assert parse_ip_link("Device \"can9\" does not exist.") is None


def test_without_iproute2_sysfs_says_up_or_down(tmp_path):
    (tmp_path / "can0").mkdir()
    (tmp_path / "can0" / "flags").write_text("0x40\n", encoding="ascii")
    down = _sysfs_link_state("can0", tmp_path)
    assert down is not None and not down.up
    (tmp_path / "can0" / "flags").write_text("0x41\n", encoding="ascii")
    up = _sysfs_link_state("can0", tmp_path)
    assert up is not None and up.up
    assert _sysfs_link_state("can1", tmp_path) is None


# -- the probe's SDO frames ---------------------------------------------------------------------
def test_sdo_upload_request_bytes():
    msg = encode_upload_request(5, 0x1018, 2)
    assert (msg.arbitration_id, bytes(msg.data)) == (0x605, bytes.fromhex("4018100200000000"))


@pytest.mark.parametrize(("data", "value", "abort"), [
    ("4300100092010200", 0x00020192, None),  # 4 bytes: device type 402, servo
    ("4B41600037020000", 0x0237, None),  # 2 bytes: a statusword
    ("8000100000000206", None, 0x06020000),  # abort: no such object
])
def test_sdo_upload_responses_decode(data, value, abort):
    answer = decode_upload_response(can.Message(arbitration_id=0x581, is_extended_id=False,
                                                data=bytes.fromhex(data)))
    assert answer is not None
    assert (answer.value, answer.abort_code) == (value, abort)
