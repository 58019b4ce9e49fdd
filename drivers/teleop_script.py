"""Scripted teleoperation, pure: parse a jog script, build operator frames, schedule them.

No bus and no clock here (`drivers.teleop_sender` does the sending), so a script's frames are a
deterministic list that tests, `wirearm jog --dry-run` and a lock-step demo can all use.

Grammar: steps separated by `;` or newlines, `#` starts a comment, case-insensitive.

    wait SECONDS                 jog stream with the deadman released (rate 0)
    jog RATE for SECONDS         deadman held at RATE (rad/s; or `10deg/s`, `0.3rad/s`)
    target ANGLE                 absolute tip-angle target (rad; or `20deg`, `0.35rad`)
    reset | run | stop           ControllerCommand RESET / RUN / STOP
    estop | release              press / release the pendant's e-stop

SECONDS may end in `s` or `ms`. Time runs on a 50 Hz frame grid: every tick carries one Jog
frame, so the controller always sees a live stream and a released deadman (never silence) once a
jog ends, which its watchdog would take for a dead pendant. An event step (target, command,
e-stop) takes one tick so two events never arrive within one control cycle. The script ends
with one more released-deadman tick.

The e-stop is maintained (`drivers.estop`): every tick also carries an EStop frame with the
pendant's e-stop state (released until `estop`, pressed until `release`), and `release` takes
`RELEASE_TICKS` ticks, long enough for the controller to take the release before the next step
(a `reset` right after it).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import can

from drivers.config import FrameIds, LimitsConfig
from drivers.errors import DriverError
from drivers.estop import RELEASE_FRAMES
from drivers.operator_auth import FrameSigner
from drivers.wirearm_codec import (
    ControllerCommand,
    ControllerCommandKind,
    EStop,
    Jog,
    Target,
    encode_controller_command,
    encode_estop,
    encode_jog,
    encode_target,
    next_counter,
)

JOG_PERIOD_S = 0.02  # 50 Hz: well inside the controller's 80 ms jog staleness window
OPERATOR_NODE_ID = 0x0F  # EStop source_node of the jog tool (bus config pendant_node_id)
RELEASE_TICKS = RELEASE_FRAMES + 1  # a release spans this many released e-stop frames
_DEFAULT_LIMITS = LimitsConfig()


class ScriptError(DriverError, ValueError):
    """A jog script that cannot be run; the message names the line and the step."""


@dataclass(frozen=True)
class Wait:
    duration_s: float


@dataclass(frozen=True)
class JogFor:
    rate_rad_s: float
    duration_s: float


@dataclass(frozen=True)
class SetTarget:
    tip_angle_rad: float


@dataclass(frozen=True)
class SendCommand:
    command: ControllerCommandKind


@dataclass(frozen=True)
class SendEStop:
    stop: bool


Step = Wait | JogFor | SetTarget | SendCommand | SendEStop

_NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?"
_DURATION = re.compile(rf"({_NUMBER})\s*(s|ms)?")
_RATE = re.compile(rf"({_NUMBER})\s*(rad/s|deg/s)?")
_ANGLE = re.compile(rf"({_NUMBER})\s*(rad|deg)?")
_JOG = re.compile(r"jog\s+(\S+(?:\s*(?:rad|deg)/s)?)\s+for\s+(.+)")
_COMMANDS = {"reset": ControllerCommandKind.RESET, "run": ControllerCommandKind.RUN,
             "stop": ControllerCommandKind.STOP}
_SYNTAX = ("wait SECONDS | jog RATE for SECONDS | target ANGLE | reset | run | stop | estop "
           "| release")


def _number(pattern: re.Pattern[str], text: str, what: str) -> tuple[float, str | None]:
    match = pattern.fullmatch(text.strip())
    if match is None:
        raise ValueError(f"{what} {text.strip()!r} is not a number with an allowed unit")
    value = float(match.group(1))
    if not math.isfinite(value):
        raise ValueError(f"{what} {text.strip()!r} is not finite")
    return value, match.group(2)


def _duration_s(text: str) -> float:
    value, unit = _number(_DURATION, text, "duration")
    seconds = value / 1000.0 if unit == "ms" else value
    if seconds < 0:
        raise ValueError(f"duration {text.strip()!r} is negative")
    return seconds


def _parse_step(text: str, limits: LimitsConfig) -> Step:
    words = text.split(maxsplit=1)
    verb, rest = words[0], (words[1] if len(words) > 1 else "")
    if verb in _COMMANDS or verb in ("estop", "release"):
        if rest:
            raise ValueError(f"{verb!r} takes no argument")
        return SendCommand(_COMMANDS[verb]) if verb in _COMMANDS else SendEStop(verb == "estop")
    if verb == "wait":
        return Wait(_duration_s(rest))
    if verb == "target":
        value, unit = _number(_ANGLE, rest, "angle")
        angle_rad = math.radians(value) if unit == "deg" else value
        if abs(angle_rad) > limits.target_limit_rad:
            raise ValueError(f"target {angle_rad:.4g} rad beyond +-{limits.target_limit_rad:g}")
        return SetTarget(angle_rad)
    if verb == "jog":
        match = _JOG.fullmatch(text)
        if match is None:
            raise ValueError("expected 'jog RATE for SECONDS'")
        value, unit = _number(_RATE, match.group(1), "rate")
        rate_rad_s = math.radians(value) if unit == "deg/s" else value
        if abs(rate_rad_s) > limits.jog_rate_limit_rad_s:
            raise ValueError(f"rate {rate_rad_s:.4g} rad/s beyond the bus limit "
                             f"+-{limits.jog_rate_limit_rad_s:g}")
        duration_s = _duration_s(match.group(2))
        if _ticks(duration_s) == 0:
            raise ValueError(f"jog shorter than one {JOG_PERIOD_S * 1e3:g} ms frame period")
        return JogFor(rate_rad_s, duration_s)
    raise ValueError(f"unknown step {verb!r} (expected {_SYNTAX})")


def parse_jog_script(text: str, limits: LimitsConfig = _DEFAULT_LIMITS) -> list[Step]:
    """The steps of a jog script; raises `ScriptError` naming the first bad step's line.

    Rates and targets beyond the bus limits are script errors, not clamped: the controller
    would reject those frames, and a demo that silently did something else would mislead.
    """
    steps: list[Step] = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        for raw in line.split("#", 1)[0].split(";"):
            step_text = " ".join(raw.lower().split())
            if not step_text:
                continue
            try:
                steps.append(_parse_step(step_text, limits))
            except ValueError as err:
                raise ScriptError(f"line {line_number}, step {step_text!r}: {err}") from err
    if not steps:
        raise ScriptError(f"empty jog script (expected steps like: {_SYNTAX})")
    return steps


def _ticks(duration_s: float) -> int:
    """Frame periods in `duration_s`, rounded to nearest (half up, so 0.03 s is 2 ticks)."""
    return math.floor(duration_s / JOG_PERIOD_S + 0.5 + 1e-9)


def step_ticks(step: Step) -> int:
    """How many 50 Hz ticks a step occupies."""
    if isinstance(step, Wait | JogFor):
        return _ticks(step.duration_s)
    return RELEASE_TICKS if isinstance(step, SendEStop) and not step.stop else 1


def script_duration_s(steps: Sequence[Step]) -> float:
    """Time from the first frame to the final release tick."""
    return JOG_PERIOD_S * sum(step_ticks(step) for step in steps)


class OperatorFrames:
    """Builds operator frames with one rolling counter per frame type (shared by the script
    scheduler and the interactive teleop, so both always send valid counter sequences)."""

    def __init__(self, ids: FrameIds, source_node: int = OPERATOR_NODE_ID,
                 signer: FrameSigner | None = None) -> None:
        self.ids = ids
        self.source_node = source_node
        self.signer = signer  # authenticated operator frames (drivers.operator_auth), or None
        self._counters = {"jog": 0, "target": 0, "command": 0, "estop": 0}

    def _counter(self, kind: str) -> int:
        counter = self._counters[kind]
        self._counters[kind] = next_counter(counter)
        return counter

    def jog(self, rate_rad_s: float, deadman: bool) -> can.Message:
        # Rate 0 whenever the deadman is released: the frame then says exactly what it means.
        rate = rate_rad_s if deadman else 0.0
        return encode_jog(self.ids.jog, Jog(rate, deadman, self._counter("jog")))

    def target(self, tip_angle_rad: float) -> can.Message:
        return encode_target(self.ids.target, Target(tip_angle_rad, self._counter("target")))

    def command(self, command: ControllerCommandKind) -> can.Message:
        return encode_controller_command(
            self.ids.command, ControllerCommand(command, self._counter("command")))

    def estop(self, stop: bool) -> can.Message:
        return encode_estop(self.ids.estop,
                            EStop(stop, self.source_node, self._counter("estop")))

    def out(self, msg: can.Message) -> list[can.Message]:
        """`msg` as it goes on the bus: followed by its Auth frame when signing (an e-stop
        press needs none, but gets one: the controller ignores it)."""
        return [msg] if self.signer is None else self.signer.signed(msg)


def scheduled_frames(steps: Sequence[Step], frames: OperatorFrames,
                     period_s: float = JOG_PERIOD_S,
                     until_s: float = 0.0) -> Iterator[tuple[float, can.Message]]:
    """(time_s from the script start, frame) for every frame of `steps`, in send order.

    After the script, released-deadman ticks (with the e-stop state) go on until `until_s`:
    a pendant that stays connected. Without them the pendant falls silent at the end, which
    the controller takes for a lost e-stop stream (a stop).

    Tick k is at k * period_s (multiplied, not summed, so times do not drift). Within a tick
    the e-stop state goes first, then an event frame, then that tick's Jog frame.
    """
    tick = 0
    pressed = False
    for step in steps:
        if isinstance(step, SendEStop):
            pressed = step.stop
        for _ in range(step_ticks(step)):
            t = tick * period_s
            yield from _timed(t, frames, frames.estop(pressed))
            if isinstance(step, SetTarget):
                yield from _timed(t, frames, frames.target(step.tip_angle_rad))
            elif isinstance(step, SendCommand):
                yield from _timed(t, frames, frames.command(step.command))
            if isinstance(step, JogFor):
                yield from _timed(t, frames, frames.jog(step.rate_rad_s, True))
            else:
                yield from _timed(t, frames, frames.jog(0.0, False))
            tick += 1
    while True:  # the final release, and the pendant staying connected until `until_s`
        yield from _timed(tick * period_s, frames, frames.estop(pressed))
        yield from _timed(tick * period_s, frames, frames.jog(0.0, False))
        tick += 1
        if tick * period_s > until_s + 1e-9:
            break


def _timed(t: float, frames: OperatorFrames,
           msg: can.Message) -> Iterator[tuple[float, can.Message]]:
    for frame in frames.out(msg):
        yield t, frame
