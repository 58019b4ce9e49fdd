"""`wirearm jog`: the script parser, the 50 Hz schedule, the sender on a simulated clock, the
keyboard mapping, and scripted jogs reaching an OperatorInput over the virtual bus."""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable, Iterator

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.bus import open_bus
from drivers.config import BusConfig, FrameIds, InterfaceConfig
from drivers.dispatch import BusReader
from drivers.jog import JogReading, OperatorInput
from drivers.teleop_script import (
    JOG_PERIOD_S,
    RELEASE_TICKS,
    JogFor,
    OperatorFrames,
    ScriptError,
    SendCommand,
    SendEStop,
    SetTarget,
    Wait,
    parse_jog_script,
    scheduled_frames,
    script_duration_s,
)
from drivers.teleop_sender import HeartbeatWatch, ScheduleSender
from drivers.wirearm_codec import ControllerCommandKind, Heartbeat
from firmware_host import cli
from firmware_host.apps.pendant import KeyTeleop, describe_heartbeat
from firmware_host.commands.jog import run_teleop
from tests.test_drivers_command import crc8_sae_j1850_bitwise

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)


def schedule(text: str) -> list[tuple[float, can.Message]]:
    return list(scheduled_frames(parse_jog_script(text), OperatorFrames(IDS)))


def jogs(frames: list[tuple[float, can.Message]]) -> list[tuple[float, codec.Jog]]:
    return [(t, codec.decode_jog(m)) for t, m in frames if m.arbitration_id == IDS.jog]


# -- parser ------------------------------------------------------------------------------------

def test_the_whole_grammar_with_units_comments_and_both_separators():
    text = """# demo
    wait 0.5; jog +0.3 for 1.0; jog -0.3 for 0.5
    JOG 10 deg/s for 200ms   # degrees per second, milliseconds
    target 20deg; target -0.25 rad; target 0.1
    reset; run; stop; estop; release
    """
    assert parse_jog_script(text) == [
        Wait(0.5), JogFor(0.3, 1.0), JogFor(-0.3, 0.5), JogFor(math.radians(10), 0.2),
        SetTarget(math.radians(20)), SetTarget(-0.25), SetTarget(0.1),
        SendCommand(ControllerCommandKind.RESET), SendCommand(ControllerCommandKind.RUN),
        SendCommand(ControllerCommandKind.STOP), SendEStop(True), SendEStop(False)]


@pytest.mark.parametrize(("text", "message"), [
    ("", "empty jog script"),
    ("# only a comment\n;;", "empty jog script"),
    ("wait 0.5; jog +0.3 fer 1.0", "line 1, step 'jog +0.3 fer 1.0': expected 'jog RATE for"),
    ("wait 0.5\njump 3", "line 2, step 'jump 3': unknown step 'jump'"),
    ("wait -1", "duration '-1' is negative"),
    ("wait soon", "duration 'soon' is not a number"),
    ("jog 0.3 for 5 min", "duration '5 min' is not a number"),
    ("jog 2.5 for 1", "rate 2.5 rad/s beyond the bus limit +-2"),
    ("jog 0.3 for 0.005", "jog shorter than one 20 ms frame period"),
    ("target 200deg", "target 3.491 rad beyond +-3.14159"),
    ("target 20 furlongs", "angle '20 furlongs' is not a number"),
    ("target nan", "not a number"),
    ("run now", "'run' takes no argument"),
])
def test_bad_scripts_name_the_line_and_the_step(text, message):
    with pytest.raises(ScriptError, match=None) as info:
        parse_jog_script(text)
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


def test_limits_come_from_the_bus_config():
    from dataclasses import replace

    from drivers.config import LimitsConfig

    limits = replace(LimitsConfig(), jog_rate_limit_rad_s=0.5)
    with pytest.raises(ScriptError, match=r"beyond the bus limit \+-0.5"):
        parse_jog_script("jog 0.6 for 1", limits)
    assert parse_jog_script("jog 0.5 for 1", limits) == [JogFor(0.5, 1.0)]


# -- schedule ----------------------------------------------------------------------------------

def test_jog_steps_give_50_hz_frames_with_deadman_rates_and_a_final_release():
    frames = schedule("wait 0.1; jog +0.3 for 1.0; jog -0.3 for 0.5")
    decoded = jogs(frames)
    # Every tick also carries the pendant's e-stop state (released): the e-stop is maintained.
    assert len(frames) == 2 * len(decoded) == 2 * (5 + 50 + 25 + 1)
    assert all(not codec.decode_estop(m).stop for _, m in frames if m.arbitration_id == IDS.estop)
    assert [t for t, _ in decoded] == pytest.approx([k * JOG_PERIOD_S for k in range(81)])
    assert [(j.deadman, j.tip_angle_rate_rad_s) for _, j in decoded] == (
        [(False, 0.0)] * 5 + [(True, 0.3)] * 50 + [(True, -0.3)] * 25 + [(False, 0.0)])
    assert [j.counter for _, j in decoded] == [k % 16 for k in range(81)]  # decode checked CRCs
    assert script_duration_s(parse_jog_script("wait 0.1; jog +0.3 for 1.0; jog -0.3 for 0.5")) \
        == pytest.approx(1.6)


def test_durations_round_to_the_nearest_frame_period():
    assert len(jogs(schedule("jog 0.1 for 0.03"))) == 2 + 1  # 1.5 periods -> 2, then release
    assert len(jogs(schedule("jog 0.1 for 0.029"))) == 1 + 1
    assert len(jogs(schedule("wait 0"))) == 1  # nothing but the release


def test_events_take_one_tick_each_before_that_ticks_jog_frame():
    frames = schedule("target 20deg; reset; run; stop; estop; release")
    ids_and_times = [(round(t / JOG_PERIOD_S), m.arbitration_id) for t, m in frames]
    # Each tick: the e-stop state, the tick's event, the Jog frame; a release takes
    # RELEASE_TICKS ticks (the controller's maintained release), then the final tick.
    events = [IDS.target, IDS.command, IDS.command, IDS.command, None] + [None] * RELEASE_TICKS
    expected = []
    for tick, event in enumerate([*events, None]):
        expected += [(tick, IDS.estop)] + ([(tick, event)] if event else []) + [(tick, IDS.jog)]
    assert ids_and_times == expected
    commands = [codec.decode_controller_command(m) for _, m in frames
                if m.arbitration_id == IDS.command]
    assert [(c.command, c.counter) for c in commands] == [
        (ControllerCommandKind.RESET, 0), (ControllerCommandKind.RUN, 1),
        (ControllerCommandKind.STOP, 2)]
    estops = [codec.decode_estop(m) for _, m in frames if m.arbitration_id == IDS.estop]
    assert [(e.stop, e.counter, e.source_node) for e in estops] == (
        [(False, k, 15) for k in range(4)] + [(True, 4, 15)]
        + [(False, 5 + k, 15) for k in range(RELEASE_TICKS + 1)])
    target = codec.decode_target(frames[1][1])
    assert target.tip_angle_rad == pytest.approx(math.radians(20), abs=1e-6)


def test_exact_bytes_of_a_short_script_are_deterministic():
    text = "jog +0.3 for 0.04; target 20deg; run; estop"
    expected = [
        (0.00, 0x010, "0f 00 df"), (0.00, 0x030, "b8 0b 01 48"),
        (0.02, 0x010, "0f 10 12"), (0.02, 0x030, "b8 0b 11 85"),
        (0.04, 0x010, "0f 20 58"), (0.04, 0x031, "8a 53 05 00 00 83"),
        (0.04, 0x030, "00 00 20 b8"),
        (0.06, 0x010, "0f 30 95"), (0.06, 0x032, "02 00 89"), (0.06, 0x030, "00 00 30 75"),
        (0.08, 0x010, "0f 41 d1"), (0.08, 0x030, "00 00 40 2c"),
        (0.10, 0x010, "0f 51 1c"), (0.10, 0x030, "00 00 50 e1")]
    for _, frame_id, hexdata in expected:  # the CRCs, checked by an independent CRC
        data = bytes.fromhex(hexdata)
        assert data[-1] == crc8_sae_j1850_bitwise(frame_id.to_bytes(2, "little") + data[:-1])
    for _ in range(2):  # a second run from fresh counters gives the same bytes
        got = [(round(t, 6), m.arbitration_id, m.data.hex(" ")) for t, m in schedule(text)]
        assert got == expected


# -- sender on a simulated clock ---------------------------------------------------------------

class SimClock:
    """time() and sleep() on a simulated clock; `before_sleep` runs at the pre-sleep time."""

    def __init__(self, start_s: float = 100.0, overshoot_s: float = 0.0) -> None:
        self.now_s = start_s
        self.overshoot_s = overshoot_s
        self.sleeps: list[float] = []
        self.before_sleep: Callable[[float], None] = lambda now: None

    def time(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.before_sleep(self.now_s)
        self.sleeps.append(seconds)
        self.now_s += seconds + self.overshoot_s


class RecordingBus(can.BusABC):
    """A fake bus that records (clock time, frame) for every send."""

    def __init__(self, clock: SimClock) -> None:
        super().__init__(channel="recording")
        self.clock = clock
        self.sent: list[tuple[float, can.Message]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.clock.time(), msg))

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_sender_sends_each_frame_at_its_scheduled_time_without_real_sleeping():
    clock = SimClock()
    bus = RecordingBus(clock)
    frames = schedule("wait 0.1; jog 0.3 for 0.2; run")
    report = ScheduleSender(bus, clock=clock.time, sleep=clock.sleep).run(frames)
    bus.shutdown()
    assert [(round(t - 100.0, 9), m.data) for t, m in bus.sent] == [
        (round(t, 9), m.data) for t, m in frames]
    assert (report.frames_scheduled, report.frames_sent) == (len(frames), len(frames))
    assert report.duration_s == pytest.approx(0.32) and report.max_lateness_s == 0.0
    assert clock.sleeps == pytest.approx([JOG_PERIOD_S] * 16)  # 17 ticks, the first at once


def test_a_late_clock_is_reported_and_no_frame_is_skipped():
    clock = SimClock(overshoot_s=0.005)  # every sleep wakes 5 ms late
    bus = RecordingBus(clock)
    frames = schedule("jog 0.3 for 0.1")
    report = ScheduleSender(bus, clock=clock.time, sleep=clock.sleep).run(frames)
    bus.shutdown()
    assert len(bus.sent) == len(frames) == 2 * 6  # Jog and EStop state every tick
    assert report.max_lateness_s == pytest.approx(0.005)
    # Absolute deadlines: the lateness does not accumulate into drift.
    assert bus.sent[-1][0] - 100.0 == pytest.approx(0.1 + 0.005)


# -- end to end over the virtual bus -----------------------------------------------------------

@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """(jog tool, controller) on a fresh virtual channel, each with its real filters."""
    config = InterfaceConfig(interface="virtual", channel=f"jog-{uuid.uuid4().hex[:8]}")
    tool = open_bus(config, receive_ids=[IDS.heartbeat])
    controller = open_bus(config, receive_ids=IDS.controller_receive_ids())
    yield tool, controller
    tool.shutdown()
    controller.shutdown()


def test_scripted_jog_reaches_the_operator_input_and_stops_after_for(buses):
    tool, controller = buses
    operator = OperatorInput.from_config(CONFIG)
    # The loop's clock is simulated, the virtual bus stamps wall time: receive at the drain.
    reader = BusReader(controller, [operator], frame_timestamps=False)
    clock = SimClock(start_s=0.0)
    seen: list[tuple[float, JogReading, ControllerCommandKind | None, float | None]] = []

    def controller_cycle(now: float) -> None:
        # What the executive does each cycle, at the time the tool's frames went out.
        reader.drain(now)
        seen.append((now, operator.jog(now), operator.take_command(), operator.take_target()))
        controller.send(codec.encode_heartbeat(IDS.heartbeat, Heartbeat(4, 0, len(seen))))

    clock.before_sleep = controller_cycle
    watch = HeartbeatWatch(IDS.heartbeat)
    sender = ScheduleSender(tool, clock=clock.time, sleep=clock.sleep, heartbeat=watch)
    sender.run(scheduled_frames(parse_jog_script(
        "wait 0.1; jog +0.3 for 0.5; wait 0.2; reset; run; target 10deg; jog -1.5 for 0.1"),
        OperatorFrames(IDS)))
    controller_cycle(clock.time())  # the final release tick

    rates = [(round(t / JOG_PERIOD_S), r.tip_angle_rate_rad_s, r.deadman) for t, r, _, _ in seen]
    assert rates == ([(k, 0.0, False) for k in range(5)]
                     + [(k, pytest.approx(0.3), True) for k in range(5, 30)]
                     + [(k, 0.0, False) for k in range(30, 43)]
                     + [(k, pytest.approx(-1.5), True) for k in range(43, 48)]
                     + [(48, 0.0, False)])
    assert all(r.fresh for _, r, _, _ in seen)  # a live stream throughout, never silence
    assert [(round(t / JOG_PERIOD_S), c) for t, _, c, _ in seen if c is not None] == [
        (40, ControllerCommandKind.RESET), (41, ControllerCommandKind.RUN)]
    targets = [(round(t / JOG_PERIOD_S), g) for t, _, _, g in seen if g is not None]
    assert [tick for tick, _ in targets] == [42]
    assert targets[0][1] == pytest.approx(math.radians(10), abs=1e-6)
    assert operator.health(clock.time()).rejected == {}
    # The tool heard the controller's heartbeat on its own (filtered) bus.
    assert watch.count == len(seen) - 1 and watch.state_name() == "RUN"
    assert describe_heartbeat(watch, clock.time()).startswith("RUN fault 0")


def test_the_command_frame_from_the_tool_reaches_take_command(buses):
    tool, controller = buses
    operator = OperatorInput.from_config(CONFIG)
    frames = OperatorFrames(IDS)
    tool.send(frames.command(ControllerCommandKind.STOP))
    BusReader(controller, [operator]).drain(0.0)
    assert operator.take_command() is ControllerCommandKind.STOP
    assert operator.take_command() is None


# -- keyboard mapping (no terminal) ------------------------------------------------------------

def make_teleop() -> KeyTeleop:
    return KeyTeleop(OperatorFrames(IDS), rate_limit_rad_s=2.0, target_limit_rad=3.14159,
                     rate_rad_s=0.2, hold_s=0.15)


def test_a_jog_key_holds_the_deadman_for_hold_s_then_releases():
    teleop = make_teleop()
    assert teleop.jog_command(0.0) == (0.0, False)
    teleop.key("up", 1.0)
    assert teleop.jog_command(1.1) == (0.2, True)
    teleop.key("j", 1.1)  # auto-repeat of the other direction
    assert teleop.jog_command(1.24) == (-0.2, True)
    assert teleop.jog_command(1.26) == (0.0, False)
    frames = [codec.decode_jog(teleop.tick(t)) for t in (1.2, 1.3)]
    assert [(f.deadman, f.tip_angle_rate_rad_s, f.counter) for f in frames] == [
        (True, pytest.approx(-0.2), 0), (False, 0.0, 1)]


def test_rate_keys_clamp_to_the_bus_limit_and_zero():
    teleop = make_teleop()
    for _ in range(100):
        teleop.key("+", 0.0)
    assert teleop.rate_rad_s == 2.0
    for _ in range(100):
        teleop.key("-", 0.0)
    assert teleop.rate_rad_s == 0.0
    line = teleop.status_line(0.0, HeartbeatWatch(IDS.heartbeat))
    assert line == "rate 0.00/2 rad/s | released | tgt +-180 deg | hb no heartbeat"


def test_command_estop_and_quit_keys():
    teleop = make_teleop()
    sent = [m for key in ("r", "g", "s") for m in teleop.key(key, 0.0)]
    assert [codec.decode_controller_command(m).command for m in sent] == [
        ControllerCommandKind.RESET, ControllerCommandKind.RUN, ControllerCommandKind.STOP]
    teleop.key("up", 0.0)
    (estop,) = teleop.key(" ", 0.01)
    assert codec.decode_estop(estop).stop
    assert teleop.jog_command(0.02) == (0.0, False)  # e-stop also drops the jog
    assert not teleop.quit
    teleop.key("q", 0.0)
    assert teleop.quit


def test_target_entry_in_degrees_with_limits_backspace_and_escape():
    teleop = make_teleop()
    teleop.key("up", 0.0)
    assert teleop.key("t", 0.0) == []
    assert teleop.jog_command(0.01) == (0.0, False)  # no jogging while typing
    for key in ("2", "5", "backspace", "0"):
        teleop.key(key, 0.0)
    assert "20_" in teleop.status_line(0.0, HeartbeatWatch(IDS.heartbeat))
    (frame,) = teleop.key("enter", 0.0)
    assert codec.decode_target(frame).tip_angle_rad == pytest.approx(math.radians(20), abs=1e-6)
    for key in ("t", "2", "0", "0", "enter"):
        assert teleop.key(key, 0.0) == []
    assert "beyond" in teleop.message
    for key in ("t", "1", "escape", "q"):
        teleop.key(key, 0.0)
    assert teleop.target_entry is None and teleop.quit


class FakeScreen:
    """The curses calls the teleop loop makes; `keys[tick]` arrive at that tick."""

    def __init__(self, keys: dict[int, list[str | int]]) -> None:
        self.keys = keys
        self.tick = 0
        self.pending: list[str | int] = []
        self.drawn: list[str] = []

    def nodelay(self, flag: bool) -> None: ...

    def keypad(self, flag: bool) -> None: ...

    def get_wch(self) -> str | int:
        import curses

        if not self.pending:
            raise curses.error("no input")
        return self.pending.pop(0)

    def getmaxyx(self) -> tuple[int, int]:
        return (24, 80)

    def erase(self) -> None: ...

    def addstr(self, row: int, col: int, text: str, attribute: int = 0) -> None:
        self.drawn.append(text)

    def refresh(self) -> None:
        self.tick += 1
        self.pending += self.keys.get(self.tick, [])


def test_teleop_loop_streams_50_hz_and_releases_the_deadman_on_quit():
    import curses

    clock = SimClock(start_s=0.0)
    bus = RecordingBus(clock)
    # Key events arrive before the loop's next tick: up (arrow code) at tick 1 and 5, 'g' at 3.
    screen = FakeScreen({1: [curses.KEY_UP], 3: ["g"], 5: ["k"], 30: ["q"]})
    screen.pending = []
    teleop = make_teleop()
    run_teleop(screen, bus, teleop, HeartbeatWatch(IDS.heartbeat), clock=clock.time,
               sleep=clock.sleep)
    bus.shutdown()
    jog_frames = [(t, codec.decode_jog(m)) for t, m in bus.sent if m.arbitration_id == IDS.jog]
    assert [t for t, _ in jog_frames[:-1]] == pytest.approx(
        [k * JOG_PERIOD_S for k in range(len(jog_frames) - 1)])
    held = [round(t / JOG_PERIOD_S) for t, j in jog_frames if j.deadman]
    # Pressed at ticks 1 and 5; each press holds for 150 ms = 7 ticks after it.
    assert held == list(range(1, 13))
    assert all(j.tip_angle_rate_rad_s == pytest.approx(0.2) for t, j in jog_frames if j.deadman)
    assert [j.counter for _, j in jog_frames] == [k % 16 for k in range(len(jog_frames))]
    assert not jog_frames[-1][1].deadman  # the release sent on the way out
    commands = [(round(t / JOG_PERIOD_S), codec.decode_controller_command(m).command)
                for t, m in bus.sent if m.arbitration_id == IDS.command]
    assert commands == [(3, ControllerCommandKind.RUN)]
    assert any("RUN sent" in text for text in screen.drawn)


# -- the command line --------------------------------------------------------------------------

def test_cli_sends_a_script_on_the_virtual_bus(capsys):
    channel = f"jogcli-{uuid.uuid4().hex[:8]}"
    with open_bus(InterfaceConfig(channel=channel)) as listener:
        status = cli.main(["jog", "--bus", "virtual", "--channel", channel,
                           "--sequence", "jog 0.2 for 0.06; run"])
        received = []
        while (msg := listener.recv(timeout=0.0)) is not None:
            received.append(msg)
    assert status == 0
    out = capsys.readouterr().out
    assert "sent 11/11 frames" in out and "last heartbeat: no heartbeat" in out
    assert [m.arbitration_id for m in received] == (
        [IDS.estop, IDS.jog] * 3 + [IDS.estop, IDS.command, IDS.jog, IDS.estop, IDS.jog])


def test_cli_dry_run_prints_the_frames_and_opens_no_bus(capsys):
    assert cli.main(["jog", "--sequence", "run", "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["0.000", "s", "0x010", "EStop", "0f", "00", "df"]
    assert lines[1].split() == ["0.000", "s", "0x032", "ControllerCommand", "02", "00", "89"]
    assert len(lines) == 5


@pytest.mark.parametrize(("argv", "message"), [
    (["--sequence", "jog +0.3 fer 1"], "bad jog script: line 1, step 'jog +0.3 fer 1'"),
    (["--script", "/nonexistent/jog.txt"], "cannot read jog script /nonexistent/jog.txt"),
    ([], "interactive jog needs a terminal"),  # pytest's stdin is not a terminal
    (["--dry-run"], "--dry-run needs --script or --sequence"),
    (["--sequence", "run", "--bus", "no-such-interface"], "cannot open no-such-interface"),
])
def test_cli_user_mistakes_are_one_line_and_non_zero(capsys, argv, message):
    assert cli.main(["jog", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_cli_reads_a_script_file_one_step_per_line(tmp_path, capsys):
    path = tmp_path / "demo.jog"
    path.write_text("# a demo\nwait 0.02\njog -5deg/s for 40ms\nstop\n", encoding="utf-8")
    assert cli.main(["jog", "--script", str(path), "--dry-run"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 2 * (1 + 2 + 1 + 1) + 1  # + EStop
