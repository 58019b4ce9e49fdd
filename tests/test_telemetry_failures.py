"""A telemetry writer whose disk fills up: the thread stops, every record it could not write is
counted as dropped, and the control loop never notices (docs/controller.md, Telemetry).

The full disk enters through the writer's constructor (`open_log`): a text file whose flushes
succeed a given number of times and then fail with ENOSPC, keeping its unflushed rows as a
buffered file does. `/dev/full`, where there is one, is the real thing.
"""

from __future__ import annotations

import errno
import io
import os
from pathlib import Path

import pytest

from firmware_host.core.executive import CycleReport
from firmware_host.core.realtime_loop import run_loop
from firmware_host.core.state_machine import State
from firmware_host.core.telemetry import COLUMNS, Record, TelemetryWriter
from tests.fake_devices import FakeClock, make_executive
from tests.loop_support import ARM, BUS, CONTROL

RECORD: Record = (0.5, 1e-5, 2e-4, "RUN", 0, *([1.25] * (len(COLUMNS) - 5)))

# The writer thread must handle its own failure: an exception escaping it is a test failure.
pytestmark = pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")


class FillingDisk(io.StringIO):
    """A log file on a disk that fills up after `good_flushes` flushes."""

    def __init__(self, good_flushes: int) -> None:
        super().__init__()
        self.good_flushes = good_flushes
        self.stored = ""     # what reached the disk
        self._pending = ""   # what sits in the file's buffer
        self.closed_by_writer = False

    def write(self, text: str) -> int:
        self._pending += text
        return len(text)

    def flush(self) -> None:
        if not self._pending:
            return
        if self.good_flushes <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.good_flushes -= 1
        self.stored += self._pending
        self._pending = ""

    def close(self) -> None:
        self.closed_by_writer = True
        try:
            self.flush()  # a real buffered file retries its buffer here, and raises again
        finally:
            super().close()

    def stored_rows(self) -> list[str]:
        return self.stored.splitlines()


def _writer_on(disk: FillingDisk, tmp_path: Path, batch_size: int = 10) -> TelemetryWriter:
    return TelemetryWriter(tmp_path / "t.csv", batch_size=batch_size,
                           open_log=lambda path: disk)


def test_a_disk_that_fills_mid_run_counts_the_rest_as_dropped(tmp_path: Path) -> None:
    disk = FillingDisk(good_flushes=3)  # the header and two batches of ten
    writer = _writer_on(disk, tmp_path)
    for _ in range(105):
        writer.record(RECORD)
    writer.close()
    assert writer.error is not None and writer.error.errno == errno.ENOSPC
    assert writer.written == 20
    assert writer.written + writer.dropped == 105  # every record is in one of the two
    rows = disk.stored_rows()
    assert rows[0] == ",".join(COLUMNS) and len(rows) == 1 + writer.written
    assert disk.closed_by_writer


def test_a_disk_full_from_the_start_writes_nothing_and_drops_everything(
        tmp_path: Path) -> None:
    disk = FillingDisk(good_flushes=0)
    writer = _writer_on(disk, tmp_path)
    for _ in range(5):  # fewer than one batch: all of it goes out at close
        writer.record(RECORD)
    writer.close()
    assert writer.error is not None and writer.error.errno == errno.ENOSPC
    assert (writer.written, writer.dropped) == (0, 5)
    assert disk.stored == ""


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this system")
def test_dev_full_is_a_disk_full_error_and_every_record_is_dropped() -> None:
    writer = TelemetryWriter("/dev/full", batch_size=10)
    for _ in range(55):
        writer.record(RECORD)
    writer.close()
    assert writer.error is not None and writer.error.errno == errno.ENOSPC
    assert (writer.written, writer.dropped) == (0, 55)


def test_the_loop_runs_every_cycle_while_the_writer_is_dead(tmp_path: Path) -> None:
    disk = FillingDisk(good_flushes=2)  # the header and one batch
    writer = _writer_on(disk, tmp_path, batch_size=16)
    executive, bus = make_executive(ARM, CONTROL, BUS, telemetry=writer)
    reports: list[CycleReport] = []
    with writer:
        timing = run_loop(executive, FakeClock(), CONTROL.period_s, duration_s=0.5,
                          before_cycle=bus.emit, on_cycle=reports.append)
    bus.shutdown()
    assert timing.cycles == len(reports) == round(0.5 / CONTROL.period_s)
    assert reports[-1].state is State.RUN  # the loop went on as if nothing had happened
    assert writer.error is not None and writer.error.errno == errno.ENOSPC
    assert writer.written == 16 and len(disk.stored_rows()) == 1 + 16
    assert writer.written + writer.dropped == timing.cycles
