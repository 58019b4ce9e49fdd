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

from drivers import wirearm_codec as codec
from drivers.bus import open_bus
from drivers.bus_monitor import BusMonitor
from drivers.config import BusConfig, FrameIds, InterfaceConfig
from drivers.wirearm_codec import EStop, Heartbeat, Tension, TensionFlag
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
        report = monitor.run_monitor(listener, BusMonitor(BusConfig()), duration_s=0.2,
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



def test_sim_records_the_plants_truth_and_its_shape(tmp_path: Path) -> None:
    import contextlib
    import io

    import numpy as np

    from controller.config.paths import shipped_root
    from controller.kinematics import joint_positions_m
    from firmware_host.cli import main
    from sim.config import load_sim_config

    path = tmp_path / "sim.mcap"
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(["sim", "--bus", "virtual", "--channel", f"sim-{uuid.uuid4().hex[:8]}",
                     "--duration", "0.5", "--status-interval", "0", "--mcap", str(path)]) == 0
    with path.open("rb") as handle:
        messages = list(make_reader(handle).iter_messages())
    truths = [json.loads(m.data) for _, c, m in messages if c.topic == "/wirearm/truth"]
    scenes = [(m.log_time, m.data) for _, c, m in messages if c.topic == "/wirearm/arm"]
    # 100 Hz and 20 Hz of plant time (a loaded machine's plant takes longer steps, not fewer
    # seconds: at least one of each, never more than the rate allows).
    assert 1 <= len(truths) <= 51 and 1 <= len(scenes) <= 11
    times = [t["time_s"] for t in truths]
    assert times == sorted(times)
    arm = load_sim_config(shipped_root() / "configs" / "sim.yaml").arm
    theta = np.array(truths[0]["joint_angle_rad"])
    expected = joint_positions_m(theta, arm.link_length_m, arm.base_angle_rad)
    schema = next(s for s, c, _ in messages if c.topic == "/wirearm/arm")
    assert schema is not None and schema.name == "foxglove.SceneUpdate"
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    scene_class = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    backbone = scene_class.FromString(scenes[0][1]).entities[0].lines[0]
    np.testing.assert_allclose([[p.x, p.y] for p in backbone.points], expected, atol=1e-12)
