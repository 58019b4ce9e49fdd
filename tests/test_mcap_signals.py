"""The MCAP survives the ways a run ends: Ctrl-C closes it cleanly (summary, every cycle), and
a killed process leaves a file readable up to its last finished chunk.

`wirearm run` on an empty virtual bus (it waits for devices that never come, then faults on the
device timeout, logging all along) in a child process, stopped by a signal.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("mcap")
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from firmware_host.apps.foxglove.channels import CYCLE_TOPIC

pytestmark = pytest.mark.slow  # lock-step runs to a file, then Ctrl-C / kill

RUN_S = 3.0


def _start_run(tmp_path: Path, channel: str) -> tuple[subprocess.Popen[str], Path]:
    mcap = tmp_path / "run.mcap"
    child = subprocess.Popen(
        [sys.executable, "-m", "firmware_host.cli", "run", "--bus", "virtual", "--channel",
         channel, "--log", str(tmp_path / "run.csv"), "--log-format", "mcap", "--mcap",
         str(mcap), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stderr is not None
    line = child.stderr.readline()  # printed once the sinks are open
    assert "MCAP log" in line, line
    time.sleep(RUN_S)
    return child, mcap


def test_ctrl_c_leaves_a_complete_file_with_every_cycle(tmp_path: Path) -> None:
    child, mcap = _start_run(tmp_path, "mcap-sigint")
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=60)
    assert child.returncode == 0
    summary = json.loads(out)
    with mcap.open("rb") as handle:
        reader = make_reader(handle)
        statistics = reader.get_summary().statistics  # type: ignore[union-attr]
        assert statistics is not None
        by_topic = {channel.topic: statistics.channel_message_counts[channel_id]
                    for channel_id, channel in reader.get_summary().channels.items()}  # type: ignore[union-attr]
    assert summary["mcap_dropped"] == 0
    assert by_topic[CYCLE_TOPIC] == summary["cycles"] > 0


def test_a_killed_run_leaves_the_chunks_it_finished(tmp_path: Path) -> None:
    child, mcap = _start_run(tmp_path, "mcap-sigkill")
    child.kill()
    child.communicate(timeout=60)
    times: list[float] = []
    channels: dict[int, str] = {}
    reader = StreamReader(mcap.open("rb"), emit_chunks=False)
    try:
        for record in reader.records:
            if type(record).__name__ == "Channel":
                channels[record.id] = record.topic  # type: ignore[attr-defined]
            if isinstance(record, Message) and channels.get(record.channel_id) == CYCLE_TOPIC:
                times.append(json.loads(record.data)["time_s"])
    except Exception as err:  # the unfinished chunk at the end: its length was never written
        assert "CHUNK" in str(err) or "EndOfFile" in type(err).__name__, err
    # Chunks are finished every second of loop time: at least one made it.
    assert times and times == sorted(times)
    assert times[-1] - times[0] >= 0.9
