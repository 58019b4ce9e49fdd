"""Real-time settings that can be checked without changing the test process's scheduling."""

from __future__ import annotations

from pathlib import Path

from firmware_host.realtime import (
    RealtimeReport,
    release_realtime_settings,
    request_zero_wakeup_latency,
)


def test_latency_request_writes_zero_and_holds_until_released(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"  # a file stands in for the PM QoS device
    report = RealtimeReport()
    report.latency_request = request_zero_wakeup_latency(report, str(device))
    assert report.latency_request is not None and not report.latency_request.closed
    assert device.read_bytes() == b"\x00\x00\x00\x00"  # a native int32 of 0 µs
    assert any("PM QoS" in line for line in report.applied)
    handle = report.latency_request
    release_realtime_settings(report)
    assert handle.closed and report.latency_request is None


def test_refused_latency_request_is_reported_not_raised(tmp_path: Path) -> None:
    report = RealtimeReport()
    handle = request_zero_wakeup_latency(report, str(tmp_path / "absent" / "device"))
    assert handle is None
    assert report.refused and "PM QoS" in report.refused[0]
    assert report.lines()[-1].startswith("not applied: PM QoS")
