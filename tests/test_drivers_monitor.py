"""`wirearm monitor` and recording, against the virtual bus."""

from __future__ import annotations

import argparse
import json
import threading
import uuid
from pathlib import Path

import can
import pytest

from controller.config.paths import (
    default_config_path,
)
from drivers import (
    wirearm_codec as codec,
)
from drivers.bus import open_bus
from drivers.bus_monitor import BusMonitor
from drivers.config import BusConfig, FrameIds, InterfaceConfig, load_bus_config
from drivers.wirearm_codec import EStop, Heartbeat, Tension, TensionFlag
from firmware_host.commands import monitor
from firmware_host.errors import UserError
from tests.conftest import REPO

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


class ScriptedBus(can.BusABC):
    """Delivers its frames, then raises KeyboardInterrupt the way Ctrl-C reaches a live
    session: the monitor's own end condition, with no clock involved."""

    def __init__(self, frames: list[can.Message]) -> None:
        super().__init__(channel="scripted")
        self.pending = list(frames)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.pending:
            raise KeyboardInterrupt
        return self.pending.pop(0), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise AssertionError("the monitor never sends")


def test_monitor_decodes_counts_and_rejects_until_ctrl_c():
    bus = ScriptedBus(sample_frames())
    seen: list[int] = []
    report = monitor.run_monitor(bus, BusMonitor(CONFIG), duration_s=None,
                                 listeners=(lambda msg: seen.append(msg.arbitration_id),))
    bus.shutdown()
    assert report["frames"] == 8 and len(seen) == 8  # every frame reached the recorder too
    tension = report["ids"]["0x041"]
    assert tension["name"] == "Tension1" and tension["count"] == 5
    assert tension["latest"] == {"tension_n": 6.5, "flags": "NONE", "counter": 4}
    assert report["ids"]["0x070"]["latest"]["cycle_counter"] == 99
    assert report["ids"]["0x5AA"]["name"] == "unknown"
    assert report["rejected"] == {"bad_crc": 1, "unknown_id": 1}
    text = monitor.format_report(report)
    assert "Tension1" in text and "tension_n=6.5" in text


def test_report_rates_are_counts_over_the_elapsed_time():
    observed = BusMonitor(CONFIG)
    for frame in sample_frames():
        observed.observe(frame)
    report = observed.report(elapsed_s=0.5)
    assert report["frames_per_s"] == 16.0 and report["ids"]["0x041"]["rate_hz"] == 10.0
    assert observed.report(elapsed_s=0.0)["ids"]["0x041"]["rate_hz"] == 0.0


def test_counter_jumps_are_counted_per_id():
    observed = BusMonitor(CONFIG)
    for counter in (0, 1, 5, 6):  # 1 -> 5 skips more than max_counter_step
        observed.observe(codec.encode_tension(IDS.tension[0], Tension(1.0, TensionFlag.NONE,
                                                                       counter)))
    # As the controller's receiver judges them: the jump, and the frame advancing from it
    # before three such frames have followed it (a replayed pair must not resynchronise).
    assert observed.report(1.0)["rejected"] == {"counter_jump": 2}


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_monitor_command_prints_json_and_records_a_replayable_log(tmp_path, capsys, suffix):
    # Digits in the name once overflowed BLF's channel field: keep a large number in it.
    channel = f"mon-{uuid.uuid4().hex[:8]}-70000"
    record = tmp_path / f"session{suffix}"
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
    # How many frames arrive in 0.6 s is the machine's business; that they are all decoded,
    # counted and recorded is ours.
    entry = report["ids"]["0x042"]
    assert entry["count"] >= 1 and entry["count"] == report["frames"]
    assert report["rejected"].get("counter_jump", 0) == 0
    recorded = list(can.LogReader(record))
    assert len(recorded) == report["frames"]
    assert [m.arbitration_id for m in recorded] == [IDS.tension[1]] * len(recorded)
    assert codec.decode_tension(recorded[-1]).tension_n == 1.0


def test_monitor_on_an_unopenable_bus_is_a_user_error():
    args = parse(["--bus", "no-such-interface", "--once"])
    with pytest.raises(UserError, match="no-such-interface"):
        args.func(args)


def test_monitor_refuses_a_non_positive_duration():
    args = parse(["--duration", "0"])
    with pytest.raises(UserError, match="duration"):
        args.func(args)


def test_the_default_config_is_the_shipped_bus_yaml():
    args = parse([])
    assert Path(args.bus_config) == default_config_path("bus.yaml")
    assert load_bus_config(args.bus_config) == load_bus_config(REPO / "configs" / "bus.yaml")


def test_the_old_config_spelling_still_names_the_bus_yaml():
    with pytest.warns(DeprecationWarning, match="--config is deprecated here, use --bus-config"):
        args = parse(["--config", str(REPO / "configs" / "bus.yaml")])
    assert Path(args.bus_config) == REPO / "configs" / "bus.yaml"
