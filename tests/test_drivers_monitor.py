"""`wirearm monitor` and recording, against the virtual bus."""

from __future__ import annotations

import argparse
import json
import threading
import uuid
from pathlib import Path

import can
import pytest

from drivers import codec
from drivers.bus import open_bus
from drivers.codec import EStop, Heartbeat, Tension, TensionFlag
from drivers.config import BusConfig, FrameIds, InterfaceConfig
from firmware_host.commands import monitor
from firmware_host.errors import UserError

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    monitor.register(parser.add_subparsers())
    return parser.parse_args(["monitor", *argv])


def sample_frames() -> list[can.Message]:
    frames = [codec.encode_tension(IDS.tension[0], Tension(2.5 + i, TensionFlag.NONE, i))
              for i in range(5)]
    frames.append(codec.encode_heartbeat(IDS.heartbeat, Heartbeat(4, 0, 99)))
    corrupt = codec.encode_estop(IDS.estop, EStop(True, 1, 0))
    frames.append(can.Message(arbitration_id=IDS.estop, is_extended_id=False,
                              data=bytes(corrupt.data[:2]) + b"\x00"))
    frames.append(can.Message(arbitration_id=0x5AA, is_extended_id=False, data=b"\x01"))
    return frames


def test_monitor_decodes_counts_and_rejects():
    channel = f"mon-{uuid.uuid4().hex[:8]}"
    config = InterfaceConfig(channel=channel)
    with open_bus(config) as listener, open_bus(config) as sender:
        for frame in sample_frames():
            sender.send(frame)
        report = monitor.run_monitor(listener, monitor.BusMonitor(CONFIG), duration_s=0.2)
    assert report["frames"] == 8
    tension = report["ids"]["0x041"]
    assert tension["name"] == "Tension1" and tension["count"] == 5
    assert tension["latest"] == {"tension_n": 6.5, "flags": "NONE", "counter": 4}
    assert report["ids"]["0x070"]["latest"]["cycle_counter"] == 99
    assert report["rejected"] == {"bad_crc": 1, "unknown_id": 1}
    text = monitor.format_report(report)
    assert "Tension1" in text and "tension_n=6.5" in text


def test_monitor_command_prints_json_and_records_a_replayable_log(tmp_path, capsys):
    # Digits in the name once overflowed BLF's channel field: keep a large number in it.
    channel = f"mon-{uuid.uuid4().hex[:8]}-70000"
    record = tmp_path / "session.blf"
    args = parse(["--bus", "virtual", "--channel", channel, "--duration", "0.6", "--json",
                  "--record", str(record)])
    stop = threading.Event()

    def send_until_stopped() -> None:
        with open_bus(InterfaceConfig(channel=channel)) as sender:
            counter = 0
            while not stop.is_set():
                sender.send(codec.encode_tension(IDS.tension[1], Tension(
                    1.0, TensionFlag.NONE, counter)))
                counter = codec.next_counter(counter)
                stop.wait(0.01)

    thread = threading.Thread(target=send_until_stopped)
    thread.start()
    try:
        assert args.func(args) == 0
    finally:
        stop.set()
        thread.join()
    report = json.loads(capsys.readouterr().out)
    entry = report["ids"]["0x042"]
    assert entry["count"] > 5 and entry["rate_hz"] > 10
    assert report["rejected"].get("counter_jump", 0) == 0
    recorded = list(can.LogReader(record))
    assert len(recorded) == report["frames"]
    assert codec.decode_tension(recorded[-1]).tension_n == 1.0


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_recording_formats_round_trip_through_python_can(tmp_path, suffix):
    path = tmp_path / f"x{suffix}"
    frames = sample_frames()
    writer = can.Logger(path)
    for frame in frames:
        writer(frame)
    writer.stop()
    back = list(can.LogReader(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, bytes(m.data)) for m in frames]


def test_monitor_on_an_unopenable_bus_is_a_user_error():
    args = parse(["--bus", "no-such-interface", "--once"])
    with pytest.raises(UserError, match="no-such-interface"):
        args.func(args)


def test_monitor_refuses_a_non_positive_duration():
    args = parse(["--duration", "0"])
    with pytest.raises(UserError, match="duration"):
        args.func(args)


def test_default_config_file_exists():
    assert Path(monitor.DEFAULT_CONFIG).is_file()
