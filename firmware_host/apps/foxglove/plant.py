"""`wirearm sim --mcap/--foxglove`: the simulated plant's truth as MCAP and a live view.

The plant's thread only keeps a truth snapshot (`Plant.truth()`, immutable) every
1 / `rate_hz` of plant time in a bounded queue (full: counted in `dropped`). A thread turns
the snapshots into `/wirearm/truth` (JSON) and, at `scene_rate_hz`, the true shape on the
controller's scene topic `/wirearm/arm` with its tip frame on `/tf`, so the same layout shows
either program.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from controller.config import ArmConfig
from firmware_host.apps.foxglove import channels as fc
from firmware_host.apps.foxglove.arm_scene import scene_update, tip_transform
from firmware_host.apps.foxglove.sdk import (
    json_channel,
    open_mcap_file,
    proto_channel,
    require_foxglove,
    start_live_server,
)
from sim.plant import Plant
from sim.truth import Truth


class PlantTelemetry:
    """An `on_tick` observer of the real-time plant (`sim.realtime.run_realtime`)."""

    def __init__(self, arm: ArmConfig, *, mcap_path: Path | None = None,
                 server_at: tuple[str, int] | None = None, attachments: Sequence[Path] = (),
                 metadata: Mapping[str, str] | None = None, rate_hz: float = 100.0,
                 scene_rate_hz: float = 20.0, queue_size: int = 256) -> None:
        sdk = require_foxglove("the simulator's MCAP log and live view")
        self.arm = arm
        self.mcap_path = mcap_path
        self._interval_s, self._scene_every = 1.0 / rate_hz, max(1, round(rate_hz / scene_rate_hz))
        self._next_s = 0.0
        self._queue: queue.Queue[Truth | None] = queue.Queue(maxsize=queue_size)
        self.dropped = self.written = 0
        self._targets: list[dict[str, Any]] = []
        self._writer: Any = None
        self.server: Any = None
        self._port: int | None = None
        if mcap_path is not None:
            context = sdk.Context()
            self._writer = open_mcap_file(mcap_path, context, attachments,
                                          {"command": "sim", **(metadata or {})})
            self._targets.append(self._channels(context))
        if server_at is not None:
            context = sdk.Context()
            self.server = start_live_server(server_at, context)
            self._port = int(self.server.port)
            self._targets.append(self._channels(context))
        self._epoch_ns: int | None = None
        self._thread = threading.Thread(target=self._run, name="foxglove-plant", daemon=True)
        self._thread.start()

    @staticmethod
    def _channels(context: Any) -> dict[str, Any]:
        from foxglove.messages import FrameTransforms, SceneUpdate

        return {"context": context,
                "truth": json_channel(context, fc.TRUTH_TOPIC, fc.TRUTH_SCHEMA),
                "scene": proto_channel(context, fc.SCENE_TOPIC, SceneUpdate),
                "tf": proto_channel(context, fc.TRANSFORMS_TOPIC, FrameTransforms)}

    @property
    def live_port(self) -> int | None:
        return self._port

    def observe(self, plant: Plant) -> None:
        """On the plant's thread after each tick: never blocks."""
        if plant.time_s < self._next_s:
            return
        self._next_s = max(self._next_s + self._interval_s, plant.time_s)
        try:
            self._queue.put_nowait(plant.truth())
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        import time

        from foxglove.messages import FrameTransforms

        count = 0
        while (truth := self._queue.get()) is not None:
            if self._epoch_ns is None:
                self._epoch_ns = time.time_ns() - round(truth.time_s * 1e9)
            stamp = self._epoch_ns + round(truth.time_s * 1e9)
            message = fc.encode({
                "time_s": truth.time_s, "tip_angle_rad": truth.tip.angle_rad,
                "tip_x_m": truth.tip.x_m, "tip_y_m": truth.tip.y_m,
                "joint_angle_rad": truth.theta_rad.tolist(),
                "arm_tension_n": truth.arm_tension_n.tolist(),
                "cell_tension_n": truth.cell_tension_n.tolist(),
                "pulley_rad": truth.pulley_rad.tolist()})
            scene = transforms = None
            if count % self._scene_every == 0:
                scene = scene_update(truth.theta_rad, self.arm, stamp).encode()
                transforms = FrameTransforms(
                    transforms=[tip_transform(truth.theta_rad, self.arm, stamp)]).encode()
            for channels in self._targets:
                channels["truth"].log(message, log_time=stamp)
                if scene is not None:
                    channels["scene"].log(scene, log_time=stamp)
                    channels["tf"].log(transforms, log_time=stamp)
            count += 1
            self.written += 1

    def close(self, timeout_s: float = 10.0) -> None:
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=timeout_s)
        self._thread.join(timeout_s)
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> PlantTelemetry:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
