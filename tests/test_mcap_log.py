"""MCAP telemetry: a short lock-step demo written with `--log-format both`, read back with the
independent `mcap` reader (and protobuf decoding from the schemas the file carries)."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")
from mcap.reader import make_reader

from controller.config import load_arm_config
from controller.config.paths import shipped_root
from controller.kinematics import joint_positions_m
from firmware_host.apps.foxglove import channels as fc
from firmware_host.apps.foxglove.mcap_log import read_mcap_telemetry
from firmware_host.cli import main
from firmware_host.core.telemetry import COLUMNS, Record, read_telemetry

DURATION_S = 3.0
RATE_HZ = 500.0  # configs/control.yaml


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("demo")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["demo", "--lockstep", "--json", "--no-plot", "--duration",
                     str(DURATION_S), "--out", str(out), "--log-format", "both"]) == 0
    summary: dict[str, Any] = json.loads(stdout.getvalue())
    path = Path(summary["mcap_path"])
    messages: dict[str, list[Any]] = {}
    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary_section = reader.get_summary()
        assert summary_section is not None
        for schema, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, []).append((schema, channel, message))
        attachments = [a.name for a in reader.iter_attachments()]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return {"summary": summary, "path": path, "messages": messages, "section": summary_section,
            "attachments": attachments, "metadata": metadata, "out": out}


def test_every_cycle_is_in_the_file_and_matches_the_csv(run: dict[str, Any]) -> None:
    summary, messages = run["summary"], run["messages"]
    assert summary["mcap_dropped"] == 0 and summary["telemetry_dropped"] == 0
    cycles = messages[fc.CYCLE_TOPIC]
    assert len(cycles) == summary["cycles"] == round(DURATION_S * RATE_HZ)
    schema, channel, _ = cycles[0]
    assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
    assert list(json.loads(schema.data)["properties"]) == list(COLUMNS)
    csv = read_telemetry(summary["telemetry_path"])
    mcap = read_mcap_telemetry(run["path"])
    for name in COLUMNS:
        np.testing.assert_allclose(mcap[name], csv[name], rtol=1e-12, equal_nan=True,
                                   err_msg=name)


def test_channels_schemas_and_rates(run: dict[str, Any]) -> None:
    messages = run["messages"]
    cycles = len(messages[fc.CYCLE_TOPIC])
    expected_schema = {
        fc.TENSION_TOPIC: ("wirearm.Tensions", "json"),
        fc.PULLEY_TOPIC: ("wirearm.Pulleys", "json"),
        fc.TIP_TOPIC: ("wirearm.TipAngle", "json"), fc.STATE_TOPIC: ("wirearm.State", "json"),
        fc.JOINTS_TOPIC: ("wirearm.JointAngles", "json"),
        fc.SCENE_TOPIC: ("foxglove.SceneUpdate", "protobuf"),
        fc.TRANSFORMS_TOPIC: ("foxglove.FrameTransforms", "protobuf"),
        fc.LOG_TOPIC: ("foxglove.Log", "protobuf"),
    }
    for topic, (name, encoding) in expected_schema.items():
        schema, channel, _ = messages[topic][0]
        assert (schema.name, channel.message_encoding) == (name, encoding), topic
    # Plot channels at 100 Hz of record time, the shape at 20 Hz once tensions exist.
    plots = len(messages[fc.TENSION_TOPIC])
    assert abs(plots - DURATION_S * 100) <= 2 and plots < cycles
    shapes = len(messages[fc.SCENE_TOPIC])
    assert 0.5 * DURATION_S * 20 < shapes <= DURATION_S * 20 + 1
    assert len(messages[fc.JOINTS_TOPIC]) == len(messages[fc.TRANSFORMS_TOPIC]) == shapes
    tension = json.loads(messages[fc.TENSION_TOPIC][-1][2].data)
    assert len(tension["measured_n"]) == 2 and all(isinstance(v, float)
                                                   for v in tension["measured_n"])


def test_state_changes_are_logs_and_the_configs_are_attached(run: dict[str, Any]) -> None:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    logs = run["messages"][fc.LOG_TOPIC]
    log_class = _message_class(logs[0][0], descriptor_pb2, descriptor_pool, message_factory)
    texts = [log_class.FromString(m.data).message for _, _, m in logs]
    assert texts[0] == "state start -> WAIT_DEVICES"
    assert "state PRETENSION -> RUN" in texts or "state READY -> RUN" in texts
    states = [json.loads(m.data)["state"] for _, _, m in run["messages"][fc.STATE_TOPIC]]
    assert states[-1] == "RUN" and len(states) == len(logs)
    assert run["attachments"] == ["arm.yaml", "control.yaml", "bus.yaml", "sim.yaml"]
    assert run["metadata"]["wirearm"]["command"] == "demo"


def test_a_scene_update_is_the_model_shape_of_the_logged_joint_angles(
        run: dict[str, Any]) -> None:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    arm = load_arm_config(shipped_root() / "configs" / "arm.yaml")
    scenes, joints = run["messages"][fc.SCENE_TOPIC], run["messages"][fc.JOINTS_TOPIC]
    scene_class = _message_class(scenes[0][0], descriptor_pb2, descriptor_pool, message_factory)
    for index in (0, len(scenes) // 2, -1):
        scene = scene_class.FromString(scenes[index][2].data)
        logged = json.loads(joints[index][2].data)
        assert scenes[index][2].log_time == joints[index][2].log_time
        theta = np.array(logged["joint_angle_rad"])
        assert theta.shape == (arm.link_count,)
        entity = scene.entities[0]
        backbone = entity.lines[0]
        points = np.array([[p.x, p.y] for p in backbone.points])
        np.testing.assert_allclose(points, joint_positions_m(theta, arm.link_length_m,
                                                             arm.base_angle_rad), atol=1e-12)
        assert len(entity.cubes) == arm.link_count + 1 and len(entity.lines) == 3
        assert math.isclose(logged["tip_angle_rad"], float(theta.sum()) + arm.base_angle_rad)
    # The arm moved during the run: the shapes are not all the same.
    first = json.loads(joints[0][2].data)["tip_angle_rad"]
    last = json.loads(joints[-1][2].data)["tip_angle_rad"]
    assert abs(last - first) > 1e-3


def test_wirearm_plot_reads_the_mcap(run: dict[str, Any], tmp_path: Path) -> None:
    png = tmp_path / "from_mcap.png"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["plot", str(run["path"]), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000


def _message_class(schema: Any, descriptor_pb2: Any, descriptor_pool: Any,
                   message_factory: Any) -> Any:
    """The protobuf class of a schema record (a serialized FileDescriptorSet)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_a_fault_is_logged_and_the_file_stays_complete(tmp_path: Path) -> None:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["demo", "--lockstep", "--json", "--no-plot", "--duration", "3",
                     "--out", str(tmp_path), "--log-format", "mcap",
                     "--inject", "loadcell-silent@2.6"]) == 0
    summary = json.loads(stdout.getvalue())
    assert summary["final_state"] == "FAULT" and summary["mcap_dropped"] == 0
    with Path(summary["mcap_path"]).open("rb") as handle:
        reader = make_reader(handle)
        logs = list(reader.iter_messages(topics=[fc.LOG_TOPIC]))
        cycles = sum(1 for _ in reader.iter_messages(topics=[fc.CYCLE_TOPIC]))
    assert cycles == summary["cycles"]
    log_class = _message_class(logs[0][0], descriptor_pb2, descriptor_pool, message_factory)
    decoded = [log_class.FromString(message.data) for _, _, message in logs]
    faults = [log for log in decoded if log.message.startswith("state RUN -> FAULT")]
    assert faults and summary["fault_reason"] in faults[0].message
    assert faults[0].level == 4  # foxglove.Log ERROR
    # The executive's own error line (a warning or worse) is forwarded too.
    assert any(log.name == "firmware_host.executive" and "FAULT:" in log.message
               for log in decoded)


def test_the_fast_cycle_encoding_is_the_json_of_the_record() -> None:
    record: Record = (0.002, 1.5e-05, -0.0, "PRETENSION", 4, math.nan, math.inf, -math.inf,
                      *[1.0 / 3.0] * 12, 7, 1e-300)
    assert len(record) == len(COLUMNS)
    assert json.loads(fc.encode_cycle(record)) == fc.cycle_message(record)
    assert json.loads(fc.encode_cycle(record))["model_tip_angle_rad"] is None


def test_every_record_is_in_the_file_or_counted_as_dropped(tmp_path: Path) -> None:
    from firmware_host.apps.foxglove.telemetry import FoxgloveTelemetry

    arm = load_arm_config(shipped_root() / "configs" / "arm.yaml")
    path = tmp_path / "burst.mcap"
    sink = FoxgloveTelemetry(arm, mcap_path=path, queue_size=1, batch_size=1)
    total = 3000
    for index in range(total):  # far faster than the thread writes: the queue overflows
        time_s = index * 1e-3
        sink.record((time_s, 0.0, 0.0, "RUN", 0, *[0.1] * 15, 0, 0.1))
    sink.close()
    with path.open("rb") as handle:
        times = [json.loads(m.data)["time_s"]
                 for _, _, m in make_reader(handle).iter_messages(topics=[fc.CYCLE_TOPIC])]
    assert sink.dropped > 0 and sink.written == len(times)
    assert len(times) + sink.dropped == total
    assert times == sorted(times)
