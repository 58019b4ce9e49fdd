"""`wirearm monitor --record bus.mcap`: every frame in /can/frames, decoded ones on their own
topic with the codec's fields, read back with the `mcap` reader."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import can
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")
from mcap.reader import make_reader

from drivers import codec
from drivers.bus import open_bus
from drivers.codec import EStop, Heartbeat, Tension, TensionFlag
from drivers.config import BusConfig, FrameIds, InterfaceConfig
from firmware_host.commands import monitor

IDS = FrameIds(BusConfig())


def _frames() -> list[can.Message]:
    frames = [codec.encode_tension(IDS.tension[0], Tension(2.5 + i, TensionFlag.NONE, i))
              for i in range(5)]
    frames.append(codec.encode_heartbeat(IDS.heartbeat, Heartbeat(4, 0, 99)))
    corrupt = codec.encode_estop(IDS.estop, EStop(True, 1, 0))
    frames.append(can.Message(arbitration_id=IDS.estop, is_extended_id=False,
                              data=bytes(corrupt.data[:2]) + b"\x00"))
    frames.append(can.Message(arbitration_id=0x5AA, is_extended_id=False, data=b"\x01"))
    return frames


def test_the_decoded_bus_is_recorded_as_mcap(tmp_path: Path) -> None:
    channel = f"mcap-{uuid.uuid4().hex[:8]}"
    path = tmp_path / "bus.mcap"
    recorder = monitor._recorder(path, BusConfig())
    with open_bus(InterfaceConfig(channel=channel)) as listener, \
            open_bus(InterfaceConfig(channel=channel)) as sender:
        for frame in _frames():
            sender.send(frame)
        report = monitor.run_monitor(listener, monitor.BusMonitor(BusConfig()), duration_s=0.2,
                                     listeners=(recorder,))
    recorder.stop()
    with path.open("rb") as handle:
        messages = [(channel.topic, json.loads(message.data))
                    for _, channel, message in make_reader(handle).iter_messages()]
    frames = [body for topic, body in messages if topic == "/can/frames"]
    assert len(frames) == report["frames"] == 8
    tensions = [body for topic, body in messages if topic == "/can/Tension1"]
    assert [t["tension_n"] for t in tensions] == [2.5, 3.5, 4.5, 5.5, 6.5]
    assert tensions[0]["flags"] == "NONE"
    assert [body["cycle_counter"] for topic, body in messages
            if topic == "/can/Heartbeat"] == [99]
    rejected = [body["rejected"] for body in frames if body["rejected"]]
    assert rejected == ["bad_crc", "unknown_id"]
    assert frames[-1]["data"] == "01"

