"""Real-time settings that can be checked without changing the test process's scheduling."""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_host.cli import main
from firmware_host.core.realtime_loop import (
    RealtimeReport,
    apply_helper_thread_settings,
    release_realtime_settings,
    request_zero_wakeup_latency,
)


def test_latency_request_holds_a_character_device_until_released() -> None:
    report = RealtimeReport()  # /dev/null stands in for /dev/cpu_dma_latency: both are chr
    report.latency_request = request_zero_wakeup_latency(report, "/dev/null")
    assert report.latency_request is not None and not report.latency_request.closed
    assert any("PM QoS" in line for line in report.applied)
    handle = report.latency_request
    release_realtime_settings(report)
    assert handle.closed and report.latency_request is None


def test_refused_latency_request_is_reported_not_raised(tmp_path: Path) -> None:
    report = RealtimeReport()
    absent = tmp_path / "cpu_dma_latency"
    handle = request_zero_wakeup_latency(report, str(absent))
    assert handle is None and not absent.exists()  # refused, and no file made in its place
    assert report.refused and "PM QoS" in report.refused[0]
    assert report.lines()[-1].startswith("not applied: PM QoS")


def test_a_regular_file_is_not_taken_for_the_pm_qos_device(tmp_path: Path) -> None:
    impostor = tmp_path / "cpu_dma_latency"
    impostor.write_bytes(b"")
    report = RealtimeReport()
    assert request_zero_wakeup_latency(report, str(impostor)) is None
    assert "not a character device" in report.refused[0]
    assert impostor.read_bytes() == b""


@pytest.mark.parametrize(("argv", "message"), [
    (["run", "--bus", "virtual", "--cpu", "0"], "--cpu 0 needs --rt"),
    (["demo", "--lockstep", "--rt", "--cpu", "4096"], "--cpu must be one of the CPUs"),
])
def test_cpu_pinning_mistakes_are_one_line_and_non_zero(capsys: pytest.CaptureFixture[str],
                                                        argv: list[str], message: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_helper_thread_settings_are_reported_applied_or_refused() -> None:
    report = RealtimeReport()
    apply_helper_thread_settings(report, None, 0, name="telemetry thread")
    assert report.refused == ["telemetry thread: not started"] and not report.applied
    report = RealtimeReport()
    apply_helper_thread_settings(report, 2**31 - 1, None, name="telemetry thread")  # no such
    assert len(report.refused) == 1 and report.refused[0].startswith(
        "telemetry thread SCHED_FIFO priority 79 (") and not report.applied
