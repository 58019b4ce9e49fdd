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
from firmware_host.apps.pendant import (
    DEFAULT_HOLD_S,
    DEFAULT_RATE_RAD_S,
    KeyTeleop,
    describe_heartbeat,
)
from firmware_host.commands.common import (
    add_bus_arguments,
    add_config_option,
    bus_config_from_args,
)
from firmware_host.errors import UserError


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
