"""`wirearm jog`: keyboard teleoperation in the terminal, or a scripted jog sequence.

Interactive (a terminal): Up/Down or k/j jog the tip angle while held, +/- change the rate,
t enter an absolute target in degrees, r RESET, g RUN, s STOP, space E-STOP, x release the
e-stop (the controller refuses a RESET while it is pressed), q quit. Jog frames
go out at 50 Hz all the time, with the deadman held only while a key came in the last
`--hold-ms`; the status line shows the rate, the limits and the controller's last heartbeat.

Scripted (`--sequence "wait 0.5; jog +0.3 for 1.0; target 20deg; run"` or `--script FILE`): the
grammar is in `drivers.teleop_script`; `--dry-run` prints the frames instead of sending them.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from drivers.bus import BusWriter, open_bus
from drivers.config import (
    BusConfig,
    FrameIds,
)
from drivers.errors import DriverError
from drivers.operator_auth import FrameSigner, OperatorKeyError, load_key
from drivers.teleop_script import (
    JOG_PERIOD_S,
    OperatorFrames,
    parse_jog_script,
    scheduled_frames,
    script_duration_s,
)
from drivers.teleop_sender import HeartbeatWatch, ScheduleSender, drain
from drivers.wirearm_codec import (
    ControllerCommandKind,
)
from firmware_host.commands.common import (
    add_bus_arguments,
    add_config_option,
    bus_config_from_args,
)
from firmware_host.errors import UserError

DEFAULT_RATE_RAD_S = 0.2
RATE_STEP_RAD_S = 0.05
DEFAULT_HOLD_S = 0.15  # > the ~30-40 ms key-repeat interval, < the 100 ms stop requirement x2

_COMMAND_KEYS = {"r": ControllerCommandKind.RESET, "g": ControllerCommandKind.RUN,
                 "s": ControllerCommandKind.STOP}
_TARGET_CHARS = set("0123456789.-+")


class KeyTeleop:
    """What the keys mean, without a terminal: keys in, frames out (tested directly).

    Terminals report key presses (and auto-repeats), never releases, so "held" means "a jog
    key arrived within `hold_s`". The first auto-repeat of a held key comes only after the
    terminal's repeat delay (often 250-500 ms), so the very start of a hold may stutter;
    a shorter `xset r rate` delay or a longer --hold-ms smooths it at the cost of a longer
    coast after a tap.
    """

    def __init__(self, frames: OperatorFrames, *, rate_limit_rad_s: float,
                 target_limit_rad: float, rate_rad_s: float = DEFAULT_RATE_RAD_S,
                 hold_s: float = DEFAULT_HOLD_S) -> None:
        self.frames = frames
        self.rate_limit_rad_s = rate_limit_rad_s
        self.target_limit_rad = target_limit_rad
        self.rate_rad_s = min(abs(rate_rad_s), rate_limit_rad_s)
        self.hold_s = hold_s
        self.direction = 0  # +1 up, -1 down, 0 none
        self.last_press_s: float | None = None
        self.target_entry: str | None = None  # text typed after 't', until Enter / Esc
        self.message = ""
        self.quit = False
        self.estop_pressed = False  # sent every tick: the e-stop is maintained (drivers.estop)

    def jog_command(self, now: float) -> tuple[float, bool]:
        """(rate rad/s, deadman) to send at `now`."""
        held = (self.direction != 0 and self.last_press_s is not None
                and now - self.last_press_s <= self.hold_s)
        return (self.direction * self.rate_rad_s, True) if held else (0.0, False)

    def tick(self, now: float) -> can.Message:
        """This tick's Jog frame (every tick, so the controller never sees silence)."""
        rate_rad_s, deadman = self.jog_command(now)
        return self.frames.jog(rate_rad_s, deadman)

    def estop_frame(self) -> can.Message:
        """This tick's EStop frame: the e-stop state, every tick (leaving the tool stops the
        arm: the controller takes a silent pendant for a pressed e-stop)."""
        return self.frames.estop(self.estop_pressed)

    def key(self, key: str, now: float) -> list[can.Message]:
        """Handle one key ("up", "down", "enter", "escape", "backspace" or a character);
        return the event frames to send at once."""
        if self.target_entry is not None:
            return self._target_key(key)
        if key in ("up", "k", "down", "j"):
            self.direction = 1 if key in ("up", "k") else -1
            self.last_press_s = now
        elif key in ("+", "="):  # '=' is '+' without shift
            self.rate_rad_s = min(self.rate_rad_s + RATE_STEP_RAD_S, self.rate_limit_rad_s)
        elif key in ("-", "_"):
            self.rate_rad_s = max(self.rate_rad_s - RATE_STEP_RAD_S, 0.0)
        elif key == " ":
            self.direction = 0
            self.message = "E-STOP sent (x releases it, then r resets)"
            self.estop_pressed = True
            return [self.frames.estop(True)]
        elif key == "x":
            self.message = "e-stop released (r to reset)"
            self.estop_pressed = False
            return [self.frames.estop(False)]
        elif key in _COMMAND_KEYS:
            command = _COMMAND_KEYS[key]
            self.message = f"{command.name} sent"
            return [self.frames.command(command)]
        elif key == "t":
            self.direction = 0  # no jogging while typing: the deadman is released
            self.target_entry = ""
        elif key == "q":
            self.quit = True
        return []

    def _target_key(self, key: str) -> list[can.Message]:
        entry = self.target_entry or ""
        if key == "escape":
            self.target_entry, self.message = None, "target cancelled"
        elif key == "backspace":
            self.target_entry = entry[:-1]
        elif key == "enter":
            self.target_entry = None
            try:
                target_rad = math.radians(float(entry))
            except ValueError:
                self.message = f"not a number of degrees: {entry!r}"
                return []
            if not abs(target_rad) <= self.target_limit_rad:
                self.message = (f"target {entry} deg beyond "
                                f"+-{math.degrees(self.target_limit_rad):.1f} deg")
                return []
            self.message = f"target {float(entry):g} deg sent"
            return [self.frames.target(target_rad)]
        elif len(key) == 1 and key in _TARGET_CHARS:
            self.target_entry = entry + key
        return []

    def status_line(self, now: float, heartbeat: HeartbeatWatch) -> str:
        """Rate, limits and heartbeat in one line that fits 80 columns; `message` goes below."""
        if self.target_entry is not None:
            return f"target (deg, Enter sends, Esc cancels): {self.target_entry}_"
        rate_rad_s, deadman = self.jog_command(now)
        jog = f"JOG {rate_rad_s:+.2f}" if deadman else "released"
        return (f"rate {self.rate_rad_s:.2f}/{self.rate_limit_rad_s:g} rad/s | {jog} | "
                f"tgt +-{math.degrees(self.target_limit_rad):.0f} deg | "
                f"hb {describe_heartbeat(heartbeat, now)}")


def describe_heartbeat(watch: HeartbeatWatch, now: float) -> str:
    age_s = watch.age_s(now)
    if watch.latest is None or age_s is None:
        return "no heartbeat"
    code = watch.latest.fault_code
    fault = f"fault {code}" + (f" {_fault_name(code)}" if code else "")
    return f"{watch.state_name()} {fault} ({age_s:.1f} s ago)"


def _fault_name(code: int) -> str:
    # The executive owns the fault codes; a jog tool without it still shows the number.
    try:
        from firmware_host.core.state_machine import FaultReason

        return FaultReason(code).name
    except (ImportError, ValueError):
        return ""


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "jog", help="keyboard teleop, or a scripted jog sequence, over CAN",
        description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_config_option(parser, "bus", ["--config"])
    add_bus_arguments(parser)
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--script", type=Path, metavar="FILE", help="jog script, one step a line")
    source.add_argument("--sequence", metavar="STEPS",
                        help='e.g. "wait 0.5; jog +0.3 for 1.0; target 20deg; reset; run"')
    parser.add_argument("--dry-run", action="store_true",
                        help="print the script's frames (time, id, data) instead of sending")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_RAD_S,
                        help="interactive: initial jog rate, rad/s")
    parser.add_argument("--hold-ms", type=float, default=DEFAULT_HOLD_S * 1e3,
                        help="interactive: deadman held this long after a key (ms)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = bus_config_from_args(args)
    text = _script_text(args)
    if text is None:
        if args.dry_run:
            raise UserError("--dry-run needs --script or --sequence")
        return _interactive(config, args)
    try:
        steps = parse_jog_script(text, config.limits)
    except ValueError as err:
        raise UserError(f"bad jog script: {err}") from err
    schedule = scheduled_frames(steps, operator_frames(config))
    if args.dry_run:
        names = {frame_id: name for name, frame_id in FrameIds(config).named_ids().items()}
        for t, msg in schedule:
            name = names.get(msg.arbitration_id, "Auth")
            print(f"{t:8.3f} s  0x{msg.arbitration_id:03X} {name:<17} "
                  f"{msg.data.hex(' ')}")
        return 0
    bus = _open(config)
    watch = HeartbeatWatch(FrameIds(config).heartbeat)
    try:
        print(f"jog: {len(steps)} steps, {script_duration_s(steps):.2f} s", flush=True)
        report = ScheduleSender(bus, send_timeout_s=config.bus.send_timeout_s,
                                heartbeat=watch).run(schedule)
    finally:
        bus.shutdown()
    print(f"jog: sent {report.frames_sent}/{report.frames_scheduled} frames in "
          f"{report.duration_s:.2f} s (max lateness {report.max_lateness_s * 1e3:.1f} ms); "
          f"last heartbeat: {describe_heartbeat(watch, time.monotonic())}")
    return 0 if report.frames_sent == report.frames_scheduled else 1


def operator_frames(config: BusConfig) -> OperatorFrames:
    """The pendant's frame builder: signing with its key when `auth.enabled` (bus.yaml)."""
    if not config.auth.enabled:
        return OperatorFrames(FrameIds(config))
    try:
        key = load_key(config.auth.key_file)
    except OperatorKeyError as err:
        raise UserError(str(err)) from err
    return OperatorFrames(FrameIds(config), signer=FrameSigner(key, config.auth.auth_id))


def _script_text(args: argparse.Namespace) -> str | None:
    if args.sequence is not None:
        return str(args.sequence)
    if args.script is None:
        return None
    try:
        return Path(args.script).read_text(encoding="utf-8")
    except OSError as err:
        raise UserError(f"cannot read jog script {args.script}: {err.strerror}") from err


def _open(config: BusConfig) -> can.BusABC:
    """The bus of `config` (with --bus/--channel already applied: `bus_config_from_args`)."""
    try:  # only heartbeats come back: the tool shows the controller's state, nothing else
        return open_bus(config.bus, receive_ids=[FrameIds(config).heartbeat])
    except DriverError as err:
        raise UserError(str(err)) from err


def _interactive(config: BusConfig, args: argparse.Namespace) -> int:
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise UserError("interactive jog needs a terminal; use --script or --sequence")
    if args.hold_ms <= 0 or not math.isfinite(args.rate):
        raise UserError("--hold-ms must be positive and --rate a number")
    import curses

    teleop = KeyTeleop(operator_frames(config),
                       rate_limit_rad_s=config.limits.jog_rate_limit_rad_s,
                       target_limit_rad=config.limits.target_limit_rad,
                       rate_rad_s=args.rate, hold_s=args.hold_ms / 1e3)
    bus = _open(config)
    try:
        curses.wrapper(lambda screen: run_teleop(
            screen, bus, teleop, HeartbeatWatch(FrameIds(config).heartbeat),
            send_timeout_s=config.bus.send_timeout_s))
    finally:
        bus.shutdown()
    return 0


_CHAR_KEYS = {"\n": "enter", "\r": "enter", "\x1b": "escape", "\x7f": "backspace",
              "\b": "backspace"}


def run_teleop(screen: Any, bus: can.BusABC, teleop: KeyTeleop, watch: HeartbeatWatch, *,
               send_timeout_s: float = 0.0, clock: Callable[[], float] = time.monotonic,
               sleep: Callable[[float], None] = time.sleep) -> None:
    """The 50 Hz teleop loop on a curses `screen` until 'q' (clock and sleep injectable)."""
    import curses

    screen.nodelay(True)
    screen.keypad(True)
    writer = BusWriter(bus, send_timeout_s=send_timeout_s)
    help_line = ("Up/Down or k/j jog  +/- rate  t target  r reset  g run  s stop  "
                 "SPACE e-stop  x release  q quit")
    next_tick = clock()
    try:
        while not teleop.quit:
            now = clock()
            events: list[can.Message] = []
            while (key := _read_key(screen)) is not None:
                events += teleop.key(key, now)
            writer.send_all([signed for msg in (*events, teleop.estop_frame(), teleop.tick(now))
                             for signed in teleop.frames.out(msg)], now)
            drain(bus, watch, now)
            _draw(screen, curses, (help_line, teleop.status_line(now, watch), teleop.message))
            next_tick += JOG_PERIOD_S  # absolute deadlines: the 50 Hz stream does not drift
            sleep(max(0.0, next_tick - clock()))
    finally:
        # Release the deadman on the way out: silence while jogging would be a JOG_LOST fault.
        teleop.direction = 0
        writer.send_all([*teleop.frames.out(teleop.estop_frame()),
                         *teleop.frames.out(teleop.tick(clock()))], clock())


def _read_key(screen: Any) -> str | None:
    import curses

    try:
        key = screen.get_wch()
    except curses.error:  # no key pending (nodelay)
        return None
    if isinstance(key, str):
        return _CHAR_KEYS.get(key, key.lower())
    special = {curses.KEY_UP: "up", curses.KEY_DOWN: "down", curses.KEY_ENTER: "enter",
               curses.KEY_BACKSPACE: "backspace"}
    return special.get(key, "")  # other function keys mean nothing here


def _draw(screen: Any, curses: Any, lines: tuple[str, str, str]) -> None:
    width = max(screen.getmaxyx()[1] - 1, 1)
    screen.erase()
    try:
        for row, (text, attribute) in enumerate(zip(lines, (0, curses.A_BOLD, 0), strict=True)):
            screen.addstr(row, 0, text[:width], attribute)
    except curses.error:
        pass  # a terminal too small to draw in is not a reason to stop the jog stream
    screen.refresh()
