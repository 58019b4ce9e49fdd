"""configs/wirearm.dbc and the codec describe the same bits (checked through cantools)."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from drivers import wirearm_codec as codec
from drivers.config import FrameIds, load_bus_config
from drivers.crc import frame_crc
from drivers.dbc import render_dbc
from drivers.layout import ALL_LAYOUTS
from drivers.wirearm_codec import (
    ControllerCommand,
    ControllerCommandKind,
    DriveCommand,
    DriveControl,
    DriveFault,
    DriveState,
    DriveStatus,
    EStop,
    Heartbeat,
    Jog,
    Target,
    Tension,
    TensionFlag,
    TruthTipAngle,
    TruthTipPosition,
)

LAYOUT_BY_NAME = {layout.name: layout for layout in ALL_LAYOUTS}

REPO = Path(__file__).resolve().parent.parent
DBC_PATH = REPO / "configs" / "wirearm.dbc"


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH)


@pytest.fixture(scope="module")
def ids() -> FrameIds:
    return FrameIds(load_bus_config(REPO / "configs" / "bus.yaml"))


def test_committed_dbc_is_the_rendering_of_the_default_config():
    assert DBC_PATH.read_text(encoding="utf-8") == render_dbc(
        load_bus_config(REPO / "configs" / "bus.yaml"))


def test_dbc_has_every_configured_frame_with_its_id(db, ids):
    in_dbc = {m.name: m.frame_id for m in db.messages}
    assert in_dbc == ids.named_ids()


def random_frames(ids: FrameIds, rng: random.Random) -> list[tuple[can.Message, dict[str, Any]]]:
    """Codec-encoded frames and the signal values cantools must decode from them."""
    pos, vel = rng.uniform(-2000, 2000), rng.uniform(-30, 30)
    counter = rng.randrange(16)
    t = rng.uniform(-100, 100)
    out: list[tuple[can.Message, dict[str, Any]]] = [
        (codec.encode_drive_command(ids.drive_command[0], DriveCommand(
            pos, vel, DriveControl.ENABLE, counter)),
         {"position_setpoint_rad": pos, "velocity_ff_rad_s": vel, "control": 1,
          "counter": counter}),
        (codec.encode_drive_status(ids.drive_status[1], DriveStatus(
            pos / 6, vel, DriveState.FAULT, DriveFault.UNDERVOLTAGE, counter, 15 - counter)),
         {"position_rad": pos / 6, "velocity_rad_s": vel, "state": 2, "faults": 4,
          "accepted_counter": counter, "counter": 15 - counter}),
        (codec.encode_tension(ids.tension[0], Tension(t, TensionFlag.SENSOR_FAULT, counter)),
         {"tension_n": t, "flags": 2, "counter": counter}),
        (codec.encode_jog(ids.jog, Jog(vel / 10, True, counter)),
         {"tip_angle_rate_rad_s": vel / 10, "deadman": 1, "counter": counter}),
        (codec.encode_target(ids.target, Target(vel / 10, counter)),
         {"tip_angle_rad": vel / 10, "counter": counter}),
        (codec.encode_controller_command(ids.command, ControllerCommand(
            ControllerCommandKind(counter % 4), counter)),
         {"command": counter % 4, "counter": counter}),
        (codec.encode_estop(ids.estop, EStop(True, 9, counter)),
         {"source_node": 9, "stop": 1, "counter": counter}),
        (codec.encode_heartbeat(ids.heartbeat, Heartbeat(5, 513, 4_000_000_000)),
         {"state": 5, "fault_code": 513, "cycle_counter": 4_000_000_000}),
        (codec.encode_truth_tip_angle(ids.truth_tip_angle, TruthTipAngle(vel / 20, 77)),
         {"tip_angle_rad": vel / 20, "step": 77}),
        (codec.encode_truth_tip_position(ids.truth_tip_position, TruthTipPosition(0.1, t / 1e3)),
         {"tip_x_m": 0.1, "tip_y_m": t / 1e3}),
    ]
    return out


@pytest.mark.parametrize("seed", range(20))
def test_cantools_decodes_what_the_codec_encodes(db, ids, seed):
    for msg, expected in random_frames(ids, random.Random(seed)):
        decoded = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        layout = LAYOUT_BY_NAME[db.get_message_by_frame_id(msg.arbitration_id).name.rstrip("12")]
        for name, value in expected.items():
            # The codec's resolution (not the DBC's) bounds the quantisation error.
            resolution = layout.signal(name).scale
            assert decoded[name] == pytest.approx(value, abs=resolution / 2 + 1e-9), (msg, name)
        if "crc" in decoded:
            assert decoded["crc"] == frame_crc(msg.arbitration_id, bytes(msg.data[:-1]))


@pytest.mark.parametrize("seed", range(5))
def test_codec_decodes_what_cantools_encodes(db, ids, seed):
    for msg, expected in random_frames(ids, random.Random(seed)):
        message = db.get_message_by_frame_id(msg.arbitration_id)
        signals = dict(expected)
        if "crc" in message.signal_tree:
            signals["crc"] = 0
            data = bytearray(message.encode(signals, scaling=True, strict=False))
            data[-1] = frame_crc(msg.arbitration_id, bytes(data[:-1]))
        else:
            data = bytearray(message.encode(signals, scaling=True, strict=False))
        assert bytes(data) == bytes(msg.data)


def test_dbc_documents_the_truth_range_and_enums(db, ids):
    status = db.get_message_by_name("DriveStatus1")
    assert status.get_signal_by_name("state").choices[2] == "FAULT"
    command = db.get_message_by_name("ControllerCommand")
    assert command.frame_id == ids.command == 0x032
    assert {int(k): str(v) for k, v in command.get_signal_by_name("command").choices.items()} \
        == {0: "NONE", 1: "RESET", 2: "RUN", 3: "STOP"}
    assert "debug/truth range" in DBC_PATH.read_text(encoding="utf-8")
    assert ids.truth_tip_angle >= 0x780 > max(ids.controller_receive_ids())
