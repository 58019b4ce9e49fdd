"""The live Foxglove view and remote jog, against a lock-step run serving on 127.0.0.1:0.

A small Foxglove WebSocket protocol client (tests/foxglove_ws.py) subscribes, receives and
publishes Teleop twists; the loop is stepped by the test, so "within 100 ms" is simulated time.
Waits on the wall clock only for the server's thread to deliver (bounded), never on timing.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from controller.config import load_arm_config
from controller.config.paths import shipped_root
from controller.control_config import load_control_config
from drivers import load_bus_config
from firmware_host.apps.foxglove import channels as fc
from firmware_host.apps.foxglove.remote_jog import RemoteJog, TeleopListener
from firmware_host.apps.foxglove.telemetry import FoxgloveTelemetry, Rates
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.state_machine import State
from sim.config import load_sim_config
from tests.foxglove_ws import FoxgloveClient, twist

CONFIGS = shipped_root() / "configs"
BATCH = 8
TWIST_RAD_S = 0.1


def _wait(condition: Callable[[], bool], timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < end, "timed out waiting for the server's thread"
        time.sleep(0.002)


@dataclass
class LiveRun:
    loop: LockstepLoop
    sink: FoxgloveTelemetry
    remote: RemoteJog
    recorded: int = 0

    def step(self, cycles: int) -> list[tuple[float, float, float]]:
        """(time, target, target rate) after each of `cycles` cycles."""
        out = []
        for _ in range(cycles):
            report, _ = self.loop.step()
            self.recorded += 1
            targets = self.loop.executive.targets
            out.append((report.time_s, targets.target_rad, targets.rate_rad_s))
        return out

    def settle(self) -> None:
        """Until the telemetry thread has written every batch handed over so far."""
        _wait(lambda: self.sink.written >= self.recorded - self.recorded % BATCH)

    def client(self) -> FoxgloveClient:
        port = self.sink.live_port
        assert port is not None and port > 0
        client = FoxgloveClient(port)
        client.read_until(lambda: fc.REMOTE_JOG_TOPIC in client.channels
                          and fc.SCENE_TOPIC in client.channels)
        return client


@contextlib.contextmanager
def _live_run(allowed: bool) -> Iterator[LiveRun]:
    arm = load_arm_config(CONFIGS / "arm.yaml")
    control = load_control_config(CONFIGS / "control.yaml")
    bus = load_bus_config(CONFIGS / "bus.yaml")
    remote = RemoteJog(allowed=allowed, jog_rate_limit_rad_s=bus.limits.jog_rate_limit_rad_s,
                       stale_after_s=bus.timing.jog_stale_after_s)
    sink = FoxgloveTelemetry(arm, server_at=("127.0.0.1", 0), listener=TeleopListener(remote),
                             remote_status=remote.status, batch_size=BATCH,
                             rates=Rates(live_rate_hz=30.0, scene_rate_hz=20.0))
    try:
        with LockstepLoop(arm, control, bus, load_sim_config(CONFIGS / "sim.yaml"),
                          telemetry=sink, remote_jog=remote) as loop:
            run = LiveRun(loop, sink, remote)
            while loop.executive.machine.state is not State.RUN:
                run.step(50)
                assert loop.cycle_index * loop.period_s < 10.0, "never reached RUN"
            yield run
    finally:
        sink.close()


@pytest.fixture(scope="module")
def allowed() -> Iterator[LiveRun]:
    with _live_run(allowed=True) as run:
        yield run


@pytest.fixture(scope="module")
def refused() -> Iterator[LiveRun]:
    with _live_run(allowed=False) as run:
        yield run


def test_a_client_receives_every_channel_at_its_rate(allowed: LiveRun) -> None:
    client = allowed.client()
    try:
        assert {fc.CYCLE_TOPIC, fc.TENSION_TOPIC, fc.PULLEY_TOPIC, fc.TIP_TOPIC,
                fc.STATE_TOPIC, fc.JOINTS_TOPIC, fc.SCENE_TOPIC, fc.TRANSFORMS_TOPIC,
                fc.LOG_TOPIC, fc.REMOTE_JOG_TOPIC} <= set(client.channels)
        assert "clientPublish" in client.server_info["capabilities"]
        client.subscribe(fc.CYCLE_TOPIC, 1)
        client.subscribe(fc.SCENE_TOPIC, 2)
        allowed.settle()  # everything recorded so far is written and sent ...
        client.drain(0.3)  # ... and received, and the subscriptions have landed
        client.received.clear()
        allowed.step(500)  # 1 s of simulated time at 500 Hz
        allowed.settle()
        client.read_until(lambda: len(client.received.get(1, [])) >= 25
                          and len(client.received.get(2, [])) >= 15)
        client.drain(0.3)
        cycles, scenes = client.received[1], client.received[2]
        # 30 Hz and 20 Hz of record time (the batch boundary may shift one either way).
        assert 28 <= len(cycles) <= 32 and 18 <= len(scenes) <= 22
        spacing_ns = [b[0] - a[0] for a, b in itertools.pairwise(cycles)]
        assert all(abs(gap - 1e9 / 30) < 2.1e6 for gap in spacing_ns)
    finally:
        client.close()


def test_a_teleop_twist_moves_the_target_and_silence_stops_it_within_100_ms(
        allowed: LiveRun) -> None:
    executive = allowed.loop.executive
    client = allowed.client()
    try:
        client.advertise(7, fc.TELEOP_TOPIC)
        client.drain(0.1)
        start = executive.targets.target_rad
        sessions = allowed.remote.sessions
        for _ in range(15):  # 300 ms of jogging, a message every 20 ms as the panel sends
            accepted = allowed.remote.accepted
            client.publish(7, twist(TWIST_RAD_S))
            _wait(lambda accepted=accepted: allowed.remote.accepted > accepted)  # type: ignore[misc]
            last_message_s = allowed.step(1)[-1][0]
            allowed.step(9)
        moved = executive.targets.target_rad - start
        assert 0.5 * TWIST_RAD_S * 0.3 < moved <= TWIST_RAD_S * 0.3 + 1e-9
        assert allowed.remote.active and allowed.remote.sessions == sessions + 1
        after = allowed.step(100)  # 200 ms of silence
        moving = [t for t, _, rate in after if rate != 0.0]
        assert moving and max(moving) <= last_message_s + 0.100
        assert after[-1][1] == after[-2][1]  # stopped
        assert not allowed.remote.active
        assert executive.machine.state is State.RUN  # a release, not a lost pendant
    finally:
        client.close()


def test_without_allow_remote_jog_a_twist_is_refused_and_counted(refused: LiveRun) -> None:
    executive = refused.loop.executive
    client = refused.client()
    try:
        client.advertise(3, fc.TELEOP_TOPIC)
        client.drain(0.1)
        before = executive.targets.target_rad
        for _ in range(3):
            client.publish(3, twist(TWIST_RAD_S))
        _wait(lambda: refused.remote.rejected["not_allowed"] == 3)
        client.read_until(lambda: bool(client.statuses))  # and the client is told why
        assert "--allow-remote-jog" in client.statuses[0]["message"]
        after = refused.step(50)
        assert all(rate == 0.0 and target == before for _, target, rate in after)
        assert refused.remote.accepted == 0 and refused.remote.sessions == 0
    finally:
        client.close()


def test_bad_input_is_counted_never_raises_and_never_passes_the_limits(
        allowed: LiveRun) -> None:
    executive = allowed.loop.executive
    remote = allowed.remote
    client = allowed.client()
    try:
        client.advertise(11, fc.TELEOP_TOPIC)
        client.advertise(12, "/not/teleop")
        client.drain(0.1)
        malformed = remote.rejected["malformed"]
        for payload in (b"{", b"[]", b'{"angular": 1}', b'{"angular": {"z": "fast"}}',
                        b'{"angular": {"z": NaN}}', b'{"angular": {"z": true}}', b"\xff"):
            client.publish(11, payload)
        client.publish(11, twist(50.0))     # beyond the jog frames' plausibility limit
        client.publish(12, twist(TWIST_RAD_S))
        _wait(lambda: remote.rejected["malformed"] == malformed + 7
              and remote.rejected["beyond_limit"] >= 1 and remote.rejected["unknown_topic"] >= 1)
        accepted = remote.accepted
        for _ in range(300):  # a flood: the newest wins, the rest are counted as superseded
            client.publish(11, twist(1.5))
        _wait(lambda: remote.accepted == accepted + 300)
        rates = [rate for _, _, rate in allowed.step(100)]
        limit = executive.control.jog_max_rate_rad_s
        assert max(abs(r) for r in rates) <= limit + 1e-12
        assert remote.superseded >= 299
        low, high = executive.targets.low_rad, executive.targets.high_rad
        assert low <= executive.targets.target_rad <= high
        assert executive.machine.state is State.RUN
    finally:
        client.close()
    allowed.step(100)
    assert not remote.active


def test_remote_jog_unit_rules() -> None:
    remote = RemoteJog(allowed=True, jog_rate_limit_rad_s=2.0, stale_after_s=0.08)
    assert remote.jog(0.0) is None
    assert remote.receive(1, twist(0.2))
    held = remote.jog(1.0)
    assert held is not None and held.deadman and held.tip_angle_rate_rad_s == 0.2
    assert not remote.receive(2, twist(0.3))  # another client while a session is on
    assert remote.rejected["other_client"] == 1
    assert remote.jog(1.08) is not None and remote.jog(1.08).deadman  # type: ignore[union-attr]
    released = remote.jog(1.0801)
    assert released is not None and not released.deadman and released.fresh
    assert remote.jog(1.1) is None
    remote.receive(1, twist(0.2))
    assert remote.jog(2.0) is not None
    remote.receive(1, twist(0.2))
    refusal = remote.jog(2.002, refuse=True)  # an e-stop ends the session at once
    assert refusal is not None and not refusal.deadman
    assert remote.rejected["estop"] == 1 and remote.sessions == 2
    remote.client_gone(1)
    assert remote.jog(2.004) is None
    assert math.isclose(remote.status()["refused"], 2)


def test_a_can_estop_overrides_a_remote_session() -> None:
    from drivers import wirearm_codec as codec
    from drivers.config import FrameIds
    from drivers.wirearm_codec import EStop

    with _live_run(allowed=True) as run:
        executive = run.loop.executive
        client = run.client()
        try:
            client.advertise(5, fc.TELEOP_TOPIC)
            client.drain(0.1)
            client.publish(5, twist(TWIST_RAD_S))
            _wait(lambda: run.remote.accepted == 1)
            run.step(5)
            assert run.remote.active
            estop_id = FrameIds(load_bus_config(CONFIGS / "bus.yaml")).estop
            run.loop.send_operator(codec.encode_estop(estop_id, EStop(True, 3, 0)))
            run.step(1)
            assert executive.machine.state is State.ESTOP and not run.remote.active
            held = executive.targets.target_rad
            for _ in range(5):  # still jogging from Foxglove: refused, the target stays
                accepted = run.remote.accepted
                client.publish(5, twist(TWIST_RAD_S))
                _wait(lambda accepted=accepted: run.remote.accepted > accepted)
                after = run.step(10)
                assert all(target == held for _, target, _ in after)
            assert run.remote.rejected["estop"] == 5 and run.remote.sessions == 1
            assert executive.machine.state is State.ESTOP
        finally:
            client.close()


def test_demo_serves_on_loopback_and_says_where(capsys: pytest.CaptureFixture[str],
                                                tmp_path: Path) -> None:
    import json

    from firmware_host.cli import main

    assert main(["demo", "--lockstep", "--json", "--no-plot", "--duration", "0.3", "--out",
                 str(tmp_path), "--foxglove", "0", "--allow-remote-jog"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    port = summary["foxglove_port"]
    assert isinstance(port, int) and port > 0
    assert f"Foxglove live view on ws://127.0.0.1:{port}; remote jog ON" in captured.err
    assert summary["remote_jog"]["allowed"] and summary["remote_jog"]["accepted"] == 0
