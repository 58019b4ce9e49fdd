"""Per-cycle telemetry, written to CSV by a thread off the loop.

The loop only appends a tuple to a list; formatting and file I/O happen on the writer thread,
which gets the records in batches. If the writer falls behind and its queue is full, a batch is
dropped and its records counted (`dropped`), never waited for. The CSV header is the column
list below (a public format: `wirearm plot` and other tools read it).
"""

from __future__ import annotations

import contextlib
import csv
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import NamedTuple, Protocol, TextIO

from firmware_host.core.state_machine import State


class TelemetryRow(NamedTuple):
    """One cycle's row: the fields are the CSV columns, in order (NaN where nothing is)."""

    time_s: float
    lateness_s: float
    compute_s: float
    state: str  # the `State` name
    fault_code: int
    target_tip_angle_rad: float
    model_tip_angle_rad: float
    truth_tip_angle_rad: float  # NaN from the executive; a simulated run joins the truth
    desired_tension1_n: float
    desired_tension2_n: float
    measured_tension1_n: float
    measured_tension2_n: float
    pulley_command1_rad: float
    pulley_command2_rad: float
    pulley_position1_rad: float
    pulley_position2_rad: float
    feedforward1_rad: float
    feedforward2_rad: float
    correction1_rad: float
    correction2_rad: float
    missed_deadlines: int
    estimated_tip_angle_rad: float


COLUMNS: tuple[str, ...] = TelemetryRow._fields
TRUTH_COLUMN = COLUMNS.index("truth_tip_angle_rad")

# What a sink takes: a `TelemetryRow`, or any tuple in its column order (a replayed log).
Record = tuple[float | int | str, ...]
# Rows formatted per hold of the GIL: a batch written in one go would hold off the loop thread
# for milliseconds (a missed deadline at 1 kHz), eight rows for well under 0.1 ms.
ROWS_PER_SLICE = 8


class TelemetrySink(Protocol):
    """What the executive records into: `record` is called from the loop and never blocks;
    `dropped` counts the records that could not be kept (the CSV writer, the MCAP/Foxglove
    sink of `firmware_host.apps.foxglove.telemetry`, or a tee of both)."""

    @property
    def dropped(self) -> int: ...

    def record(self, values: Record) -> None: ...


def _open_log(path: Path) -> TextIO:
    return path.open("w", newline="", encoding="utf-8")


class TelemetryWriter:
    """Background CSV writer: records batched in the loop, written by a thread.

    The loop appends to a plain list (no lock); every `batch_size` records the list is handed
    to the writer thread through a bounded queue, so the thread wakes (and takes the GIL) a
    few times a second instead of every cycle. A full queue drops the batch and counts its
    records in `dropped`: the loop never waits for the disk. `written` counts records flushed
    to the file; every recorded row ends up in exactly one of the two.
    """

    def __init__(self, path: str | Path, queue_size: int = 64, batch_size: int = 256, *,
                 open_log: Callable[[Path], TextIO] = _open_log) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._queue: queue.Queue[list[Record] | None] = queue.Queue(maxsize=queue_size)
        self._batch: list[Record] = []
        self._batch_size = batch_size
        # One counter per thread: `+=` on a shared attribute could lose an update.
        self._dropped_in_loop = 0
        self._dropped_in_writer = 0
        self.written = 0
        self.error: OSError | None = None  # why the writer stopped, if it did
        # Opened here: a log that cannot be written is a start-up error, not a silent loss.
        self._handle = open_log(self.path)
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    @property
    def thread_id(self) -> int | None:
        """The writer thread's native id (for `realtime.apply_helper_thread_settings`)."""
        return self._thread.native_id

    @property
    def dropped(self) -> int:
        """Records lost: batches the queue had no room for, and everything after (and in)
        the batch during which the writer failed."""
        return self._dropped_in_loop + self._dropped_in_writer

    def record(self, values: Record) -> None:
        """Called from the loop: never blocks."""
        self._batch.append(values)
        if len(self._batch) >= self._batch_size:
            self._hand_over()

    def _hand_over(self) -> None:
        batch, self._batch = self._batch, []
        if self.error is not None:
            self._dropped_in_loop += len(batch)
            return
        try:
            self._queue.put_nowait(batch)
        except queue.Full:
            self._dropped_in_loop += len(batch)

    def _run(self) -> None:
        handle = self._handle
        batch: list[Record] | None = None
        try:
            writer = csv.writer(handle)
            writer.writerow(COLUMNS)
            handle.flush()
            while (batch := self._queue.get()) is not None:
                for start in range(0, len(batch), ROWS_PER_SLICE):
                    writer.writerows(batch[start:start + ROWS_PER_SLICE])
                    # writerows is one C call that holds the GIL throughout (~10 µs a row
                    # here, 2.6 ms a batch): between slices the loop thread may run.
                    time.sleep(0)
                handle.flush()  # so that `written` means on the file, not in a buffer
                self.written += len(batch)
        except OSError as err:  # disk full, device gone: stop writing, keep counting
            self.error = err
            failed = len(batch) if batch is not None else 0  # the batch being written
            self._dropped_in_writer += failed + self._drain_queue()
        finally:
            # After a failed write the buffer still holds rows, and closing retries them.
            with contextlib.suppress(OSError):
                handle.close()

    def _drain_queue(self) -> int:
        """Empty the queue; the number of records it held."""
        records = 0
        while True:
            try:
                batch = self._queue.get_nowait()
            except queue.Empty:
                return records
            if batch is not None:
                records += len(batch)

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush everything recorded and stop the thread (bounded: a dead disk cannot hang
        the caller)."""
        if not self._thread.is_alive():  # the writer failed: nothing will take the queue
            # (including a batch handed over between its failure and its last drain)
            self._dropped_in_loop += len(self._batch) + self._drain_queue()
            self._batch = []
            return
        if self._batch:
            batch, self._batch = self._batch, []
            try:
                self._queue.put(batch, timeout=timeout_s)
            except queue.Full:
                self._dropped_in_loop += len(batch)
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=timeout_s)
        self._thread.join(timeout_s)
        if not self._thread.is_alive():  # a batch put after the writer's last drain
            self._dropped_in_loop += self._drain_queue()

    def __enter__(self) -> TelemetryWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def _number(column: str, text: str) -> float:
    if column == "state":
        return float(State[text].value)
    return float(text) if text else float("nan")


def read_telemetry(path: str | Path) -> dict[str, list[float]]:
    """Columns of a telemetry CSV as float lists (the state name as its numeric value)."""
    with Path(path).open(newline="", encoding="utf-8") as handle:
        rows: Iterator[list[str]] = csv.reader(handle)
        header: Sequence[str] = next(rows)
        missing = [c for c in ("time_s", "state") if c not in header]
        if missing:
            raise ValueError(f"{path} is not a wirearm telemetry CSV (no column {missing[0]})")
        columns: dict[str, list[float]] = {name: [] for name in header}
        for row in rows:
            for name, text in zip(header, row, strict=True):
                columns[name].append(_number(name, text))
    return columns
