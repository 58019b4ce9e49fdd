"""The pendant's key map: what each key of `wirearm jog` means, as frames (no terminal here).

Up/Down or k/j jog the tip angle while held, +/- change the rate, t enter an absolute target in
degrees, r RESET, g RUN, s STOP, space E-STOP, x release the e-stop, q quit. Keys in, frames
out, so the map is tested without a terminal; `firmware_host.commands.jog` runs it in curses.
"""

from __future__ import annotations

import math

import can

from drivers.teleop_script import OperatorFrames
from drivers.teleop_sender import HeartbeatWatch
from drivers.wirearm_codec import ControllerCommandKind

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
