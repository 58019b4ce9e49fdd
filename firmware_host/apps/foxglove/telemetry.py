"""Telemetry as MCAP and as a live Foxglove view, written by a thread off the loop.

`FoxgloveTelemetry` is a telemetry sink like the CSV writer (`TelemetrySink`): the loop
appends each record to a list, whole batches go to a thread through a bounded queue, a full
queue drops the batch and counts it (`dropped`), the loop never waits. The thread turns the
records into the channels of `firmware_host.apps.foxglove.channels` on two foxglove-sdk contexts:
the file's (every record; the plot channels at `plot_rate_hz`; the shape at `scene_rate_hz`)
and the live server's (all decimated to `live_rate_hz`, the shape at `scene_rate_hz`).

The shape is the model's: the forward statics of the measured tensions (warm-started from the
previous solution), on the thread, a few tens of times a second. State changes, faults and the
package's warnings (remote jog sessions among them) become `foxglove.Log` messages. The
configs used are attachments; the run's settings a metadata record. The writer finishes its
chunk every `flush_interval_s` of record time, so a killed process leaves a file readable up to
its last chunk; `close()` writes the summary (Ctrl-C and faults end through it).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import queue
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.config import ArmConfig
from controller.forward import forward_statics
from controller.statics import StaticsModel, TipLoad
from firmware_host.apps.foxglove import channels as fc
from firmware_host.apps.foxglove.arm_scene import scene_update, tip_transform
from firmware_host.apps.foxglove.sdk import (
    json_channel,
    open_mcap_file,
    proto_channel,
    require_foxglove,
    start_live_server,
)
from firmware_host.core.telemetry import Record
from firmware_host.errors import UserError

if TYPE_CHECKING:
    import foxglove

log = logging.getLogger("firmware_host.foxglove_telemetry")

FORWARDED_LOGGERS = ("firmware_host", "drivers")
YIELD_EVERY_S = 200e-6  # the thread's longest run of Python between two GIL hand-overs
YIELD_FOR_S = 50e-6


@dataclass(frozen=True)
class Rates:
    """How often each kind of message goes out, in Hz of record time."""

    plot_rate_hz: float = 100.0   # the file's plot channels (the cycle channel has every record)
    scene_rate_hz: float = 20.0   # the shape (a forward-statics solve each), file and live
    live_rate_hz: float = 30.0    # everything else on the live view
    flush_interval_s: float = 1.0


class _Slot:
    """Due once per interval of record time."""

    def __init__(self, rate_hz: float) -> None:
        self.interval_s = 1.0 / rate_hz
        self.next_s = -float("inf")

    def due(self, time_s: float) -> bool:
        if time_s < self.next_s:
            return False
        self.next_s = max(self.next_s + self.interval_s, time_s)
        return True


class _Channels:
    """One context's channels."""

    def __init__(self, context: foxglove.Context) -> None:
        from foxglove.messages import FrameTransforms, Log, SceneUpdate

        self.context = context  # held: a context dropped closes its channels
        self.cycle = json_channel(context, fc.CYCLE_TOPIC, fc.CYCLE_SCHEMA)
        self.tension = json_channel(context, fc.TENSION_TOPIC, fc.TENSION_SCHEMA)
        self.pulley = json_channel(context, fc.PULLEY_TOPIC, fc.PULLEY_SCHEMA)
        self.tip = json_channel(context, fc.TIP_TOPIC, fc.TIP_SCHEMA)
        self.state = json_channel(context, fc.STATE_TOPIC, fc.STATE_SCHEMA)
        self.joints = json_channel(context, fc.JOINTS_TOPIC, fc.JOINTS_SCHEMA)
        self.remote = json_channel(context, fc.REMOTE_JOG_TOPIC, fc.REMOTE_JOG_SCHEMA)
        self.scene = proto_channel(context, fc.SCENE_TOPIC, SceneUpdate)
        self.transforms = proto_channel(context, fc.TRANSFORMS_TOPIC, FrameTransforms)
        self.log = proto_channel(context, fc.LOG_TOPIC, Log)


class _LogForwarder(logging.Handler):
    """Keeps the package's warnings for the thread (the loop only appends to a deque)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.pending: collections.deque[logging.LogRecord] = collections.deque(maxlen=1000)

    def emit(self, record: logging.LogRecord) -> None:
        self.pending.append(record)


class FoxgloveTelemetry:
    """A telemetry sink writing MCAP (`mcap_path`) and/or serving a live view (`server_at`)."""

    def __init__(self, arm: ArmConfig, *, mcap_path: str | Path | None = None,
                 server_at: tuple[str, int] | None = None, listener: Any = None,
                 remote_status: Any = None, known_load: TipLoad | None = None,
                 attachments: Sequence[Path] = (), metadata: Mapping[str, str] | None = None,
                 rates: Rates = Rates(), queue_size: int = 64, batch_size: int = 64) -> None:
        self._sdk = require_foxglove("MCAP logs and the Foxglove live view")
        self.arm = arm
        self.rates = rates
        self.mcap_path = None if mcap_path is None else Path(mcap_path)
        self._queue: queue.Queue[list[Record] | None] = queue.Queue(maxsize=queue_size)
        self._batch: list[Record] = []
        self._batch_size = batch_size
        self.yield_every_s = YIELD_EVERY_S
        self._loop_dropped = 0    # each counter has one writing thread
        self._thread_dropped = 0
        self.written = 0
        self.scene_errors = 0   # shapes not solved (the forward statics did not converge)
        self.write_errors = 0   # records the thread failed to write (logged once)
        self._model = StaticsModel(arm)
        self._load = known_load or TipLoad(0.0, 0.0, 0.0)
        self._theta = np.zeros(arm.link_count)
        self._remote_status = remote_status  # () -> dict, the remote jog's counters
        self._file: _Channels | None = None
        self._live: _Channels | None = None
        self._writer: Any = None
        self.server: Any = None
        self._port: int | None = None
        if self.mcap_path is not None:
            context = self._sdk.Context()
            self._writer = open_mcap_file(self.mcap_path, context, attachments, {
                "columns": ",".join(fc.CYCLE_SCHEMA["properties"]), **(metadata or {})})
            self._file = _Channels(context)
        if server_at is not None:
            context = self._sdk.Context()
            try:
                self.server = start_live_server(server_at, context, listener)
            except UserError:
                if self._writer is not None:
                    self._writer.close()
                raise
            self._live = _Channels(context)
            self._port = int(self.server.port)
            if listener is not None and hasattr(listener, "notify"):
                listener.notify = self._warn_clients
        self._epoch_ns = self._stamp_ns = 0
        self._first_s: float | None = None
        self._last_state: tuple[str, int] | None = None
        self._slots = {"plot": _Slot(rates.plot_rate_hz), "scene": _Slot(rates.scene_rate_hz),
                       "live": _Slot(rates.live_rate_hz),
                       "flush": _Slot(1.0 / rates.flush_interval_s)}
        self._forwarder = _LogForwarder()
        for name in FORWARDED_LOGGERS:
            logging.getLogger(name).addHandler(self._forwarder)
        self._thread = threading.Thread(target=self._run, name="foxglove-telemetry",
                                        daemon=True)
        self._thread.start()

    @property
    def live_port(self) -> int | None:
        """The port the live server listens (or listened) on; None without one."""
        return self._port

    def _warn_clients(self, message: str) -> None:
        from foxglove import StatusLevel

        if self.server is not None:
            self.server.publish_status(message, StatusLevel.Warning, id="wirearm-remote-jog")

    @property
    def dropped(self) -> int:
        """Records not in the file: batches the queue had no room for, records not written."""
        return self._loop_dropped + self._thread_dropped

    # -- the loop's side -------------------------------------------------------------------
    def record(self, values: Record) -> None:
        """Called from the loop: never blocks."""
        self._batch.append(values)
        if len(self._batch) >= self._batch_size:
            self._hand_over()

    def _hand_over(self) -> None:
        batch, self._batch = self._batch, []
        try:
            self._queue.put_nowait(batch)
        except queue.Full:
            self._loop_dropped += len(batch)

    # -- the thread ------------------------------------------------------------------------
    def _run(self) -> None:
        yielded_s = time.perf_counter()
        while (batch := self._queue.get()) is not None:
            for values in batch:
                try:
                    self._write(values)
                    self.written += 1
                except Exception:
                    if not self.write_errors:
                        log.exception("telemetry record not written to MCAP / Foxglove")
                    self.write_errors += 1
                    self._thread_dropped += 1
                # This thread's Python work holds the GIL; a loop thread waking for its
                # deadline would wait for the interpreter's switch interval (5 ms). A short
                # real sleep now and then hands the GIL over at once instead.
                now_s = time.perf_counter()
                if now_s - yielded_s > self.yield_every_s:
                    time.sleep(YIELD_FOR_S)
                    yielded_s = time.perf_counter()
            self._forward_logs()

    def _time_ns(self, time_s: float) -> int:
        if self._first_s is None:  # record time, anchored at the wall clock of the first
            self._first_s, self._epoch_ns = time_s, time.time_ns()
        return self._epoch_ns + round((time_s - self._first_s) * 1e9)

    def _write(self, values: Record) -> None:
        time_s = float(values[0])
        stamp = self._stamp_ns = self._time_ns(time_s)
        file, live, slots = self._file, self._live, self._slots
        live_due = live is not None and slots["live"].due(time_s)
        if file is not None:
            file.cycle.log(fc.encode_cycle(values), log_time=stamp)
            if slots["plot"].due(time_s):
                self._log_plots(file, values, stamp)
            if slots["flush"].due(time_s) and self.written:
                self._writer.flush()
        if live is not None and live_due:
            live.cycle.log(fc.encode_cycle(values), log_time=stamp)
            self._log_plots(live, values, stamp)
            live.state.log(fc.encode(fc.state_message(values)), log_time=stamp)
            if self._remote_status is not None:
                live.remote.log(fc.encode({"time_s": time_s, **self._remote_status()}),
                                log_time=stamp)
        state = fc.record_state(values)
        if state != self._last_state:
            self._state_changed(values, state, stamp)
        if slots["scene"].due(time_s):
            self._log_shape(values, stamp)

    def _targets(self) -> list[_Channels]:
        return [c for c in (self._file, self._live) if c is not None]

    @staticmethod
    def _log_plots(channels: _Channels, values: Record, stamp: int) -> None:
        channels.tension.log(fc.encode(fc.tension_message(values)), log_time=stamp)
        channels.pulley.log(fc.encode(fc.pulley_message(values)), log_time=stamp)
        channels.tip.log(fc.encode(fc.tip_message(values)), log_time=stamp)

    def _state_changed(self, values: Record, state: tuple[str, int], stamp: int) -> None:
        from foxglove.messages import Log, LogLevel, Timestamp

        previous, self._last_state = self._last_state, state
        name, code = state
        was = "start" if previous is None else previous[0]
        level = (LogLevel.Error if name == "FAULT" else
                 LogLevel.Warning if name == "ESTOP" else LogLevel.Info)
        text = f"state {was} -> {name}" + (f" ({fc.fault_name(code)})" if code else "")
        message = Log(timestamp=Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000),
                      level=level, message=text, name="firmware_host.executive").encode()
        state_message = fc.encode(fc.state_message(values))
        for channels in self._targets():
            channels.log.log(message, log_time=stamp)
            channels.state.log(state_message, log_time=stamp)

    def _forward_logs(self) -> None:
        from foxglove.messages import Log, LogLevel, Timestamp

        levels = {logging.WARNING: LogLevel.Warning, logging.ERROR: LogLevel.Error,
                  logging.CRITICAL: LogLevel.Fatal}
        pending = self._forwarder.pending
        while pending:
            record = pending.popleft()
            # Stamped with the newest record's time: the loop's clock (simulated in a
            # lock-step run), which the wall-clock time of the line is not.
            stamp = self._stamp_ns if self._first_s is not None else int(record.created * 1e9)
            message = Log(timestamp=Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000),
                          level=levels.get(record.levelno, LogLevel.Info),
                          message=record.getMessage(), name=record.name,
                          file=record.pathname, line=record.lineno).encode()
            for channels in self._targets():
                channels.log.log(message, log_time=stamp)

    def _log_shape(self, values: Record, stamp: int) -> None:
        tensions = fc.measured_tensions(values)
        if tensions is None or min(tensions) < 0.0:
            return
        try:
            solution = forward_statics(self._model, tensions, self._load, self._theta)
        except Exception:  # no equilibrium from this start: skip this one, start afresh
            self.scene_errors += 1
            self._theta = np.zeros(self.arm.link_count)
            return
        theta = solution.theta_rad
        self._theta = theta
        time_s = float(values[0])
        joints = fc.encode({"time_s": time_s, "joint_angle_rad": theta.tolist(),
                            "tip_angle_rad": self.arm.base_angle_rad + float(theta.sum()),
                            "tension_n": list(tensions),
                            "source": "forward statics of the measured tensions"})
        scene = scene_update(theta, self.arm, stamp).encode()
        from foxglove.messages import FrameTransforms

        transforms = FrameTransforms(transforms=[tip_transform(theta, self.arm, stamp)]).encode()
        for channels in self._targets():
            channels.joints.log(joints, log_time=stamp)
            channels.scene.log(scene, log_time=stamp)
            channels.transforms.log(transforms, log_time=stamp)

    # -- closing ---------------------------------------------------------------------------
    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything recorded, finish the file, stop the server (bounded)."""
        for name in FORWARDED_LOGGERS:
            logging.getLogger(name).removeHandler(self._forwarder)
        if self._thread.is_alive():
            if self._batch:
                batch, self._batch = self._batch, []
                try:
                    self._queue.put(batch, timeout=timeout_s)
                except queue.Full:
                    self._loop_dropped += len(batch)
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=timeout_s)
            self._thread.join(timeout_s)
        else:
            self._loop_dropped += len(self._batch)
            self._batch = []
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> FoxgloveTelemetry:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
