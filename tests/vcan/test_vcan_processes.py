"""Frames from other processes: a Python injector, can-utils' ``cansend``, a sender killed
mid-run. The controller/plant process tests of this tier build on the same ``processes`` fixture.
"""

from __future__ import annotations

import shutil
import subprocess
import time

import pytest

from tests.vcan.conftest import BusFactory
from tests.vcan.helpers import recv_all
from tests.vcan.processes import ProcessGroup

#: A child that sends ``count`` frames 0x2A0.. on ``channel``, then prints "done".
INJECT = """
import sys
from can.interfaces.socketcan import SocketcanBus
import can
channel, count = sys.argv[1], int(sys.argv[2])
bus = SocketcanBus(channel=channel)
for i in range(count):
    bus.send(can.Message(arbitration_id=0x2A0 + i, is_extended_id=False, data=[i]))
bus.shutdown()
print("done", flush=True)
"""

#: A child that sends frame 0x2B0 every 20 ms, counting up, until it is killed.
HEARTBEAT = """
import sys, time
from can.interfaces.socketcan import SocketcanBus
import can
bus = SocketcanBus(channel=sys.argv[1])
n = 0
print("ready", flush=True)
while True:
    bus.send(can.Message(arbitration_id=0x2B0, is_extended_id=False, data=n.to_bytes(4, "little")))
    n += 1
    time.sleep(0.02)
"""

STARTUP_S = 120.0  # importing python-can under TCG takes seconds; be generous


def test_frames_from_another_process_reach_a_reader(
    open_bus: BusFactory, processes: ProcessGroup, vcan0: str
) -> None:
    reader = open_bus(can_filters=[{"can_id": 0x2A0, "can_mask": 0x7F0, "extended": False}])
    child = processes.start_python(INJECT, vcan0, "5")
    out, err = child.communicate(timeout=STARTUP_S)
    assert child.returncode == 0, err
    assert out.strip() == "done"
    got = recv_all(reader, count=5, timeout=30)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (0x2A0 + i, bytes([i])) for i in range(5)
    ]


@pytest.mark.skipif(shutil.which("cansend") is None, reason="no cansend (apt install can-utils)")
def test_cansend_injects_frames_of_every_kind(open_bus: BusFactory, vcan0: str) -> None:
    """Frames a foreign tool writes: standard, extended, remote, short, FD and error frames."""
    reader = open_bus(fd=True)
    frames = ["2C1#DEADBEEF", "1F2C0002#01", "2C3#R", "2C4#", "2C5##1" + "11" * 12, "20000004#0004"]
    for frame in frames:
        subprocess.run(["cansend", vcan0, frame], check=True, timeout=STARTUP_S)

    got = [
        m
        for m in recv_all(reader, count=50, timeout=30, idle=3)
        if m.is_error_frame or m.arbitration_id in {0x2C1, 0x1F2C0002, 0x2C3, 0x2C4, 0x2C5}
    ]
    summary = [
        (
            m.arbitration_id,
            m.is_extended_id,
            m.is_remote_frame,
            m.is_fd,
            m.is_error_frame,
            bytes(m.data),
        )
        for m in got
    ]
    assert summary == [
        (0x2C1, False, False, False, False, bytes.fromhex("DEADBEEF")),
        (0x1F2C0002, True, False, False, False, b"\x01"),
        (0x2C3, False, True, False, False, b""),
        (0x2C4, False, False, False, False, b""),
        (0x2C5, False, False, True, False, b"\x11" * 12),
        (0x004, False, False, False, True, b"\x00\x04"),
    ]


def test_a_killed_sender_stops_mid_run(
    open_bus: BusFactory, processes: ProcessGroup, vcan0: str
) -> None:
    """What the plant-killed and controller-killed tests rely on: after SIGKILL the frames stop
    at once and the reader notices the silence; nothing is left running (the fixture checks)."""
    reader = open_bus(can_filters=[{"can_id": 0x2B0, "can_mask": 0x7FF, "extended": False}])
    child = processes.start_python(HEARTBEAT, vcan0)
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "ready"
    alive = recv_all(reader, count=5, timeout=STARTUP_S)
    counters = [int.from_bytes(m.data, "little") for m in alive]
    assert len(counters) == 5
    assert counters == sorted(counters)

    processes.kill(child)
    assert child.wait(timeout=30) != 0
    recv_all(reader, count=10_000, timeout=30, idle=1)  # what was in flight when it died
    silence_from = time.monotonic()
    assert recv_all(reader, count=1, timeout=3) == []
    assert time.monotonic() - silence_from >= 2.5
