"""Operator input: jog (tip-angle rate with deadman), absolute target, controller commands
(reset, run, stop) and emergency stop."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from drivers.config import BusConfig, FrameIds
from drivers.estop import EStopSupervisor
from drivers.frame_supervisor import COUNTER_OF, FrameSupervisor, V, log, outside
from drivers.health import Health, RejectionCounter
from drivers.operator_auth import FrameAuthenticator
from drivers.wirearm_codec import (
    ControllerCommandKind,
    Jog,
    decode_controller_command,
    decode_estop,
    decode_jog,
    decode_target,
)


@dataclass(frozen=True)
class JogReading:
    tip_angle_rate_rad_s: float  # 0 unless fresh and the deadman is held
    deadman: bool  # False when stale: a silent pendant is a released deadman
    fresh: bool


_RELEASED_FRESH = JogReading(0.0, False, True)
_RELEASED_STALE = JogReading(0.0, False, False)  # a silent pendant is a released deadman


class OperatorInput:
    """The jog pendant and e-stop as the controller sees them.

    `jog(now)` is safe by construction: a stale jog or a released deadman reads as rate 0. A
    press (a valid e-stop frame with `stop` set, or the pendant's e-stop stream lost: see
    `drivers.estop`) latches `estop_requested` until `clear_estop()` (the executive's explicit
    reset); a release alone never clears it. `estop_asserted` says whether a node that pressed
    has not released yet (a maintained release: `drivers.estop`): while it has not, a reset is
    refused. `supervise_estop(now)` runs once per cycle. Targets and controller
    commands are events: `take_target()` / `take_command()` return the newest valid one once.
    """

    def __init__(self, jog_id: int, target_id: int, estop_id: int, command_id: int, *,
                 jog_rate_limit_rad_s: float,
                 target_limit_rad: float, jog_stale_after_s: float, max_counter_step: int = 2,
                 log_interval_s: float = 1.0, estop_stale_after_s: float = 0.1,
                 pendant_node_id: int = 0, auth: FrameAuthenticator | None = None) -> None:
        self.auth = auth  # None: no tags asked (the default; drivers.operator_auth)
        self._rejections = RejectionCounter("operator", log_interval_s=log_interval_s, logger=log)

        def supervise(name: str, frame_id: int, decode: Callable[[can.Message], V],
                      counter_of: Callable[[V], int] | None,
                      plausible: Callable[[V], str | None],
                      *, stale_after_s: float) -> FrameSupervisor[V]:
            return FrameSupervisor(name, frame_id, decode, counter_of, plausible,
                                   stale_after_s=stale_after_s, max_counter_step=max_counter_step,
                                   log_interval_s=log_interval_s, rejections=self._rejections)

        self._jog = supervise(
            "jog", jog_id, decode_jog, COUNTER_OF,
            lambda j: _beyond("jog rate", j.tip_angle_rate_rad_s, jog_rate_limit_rad_s),
            stale_after_s=jog_stale_after_s)
        # Targets, commands and e-stops are events, not streams: "stale" only resets their
        # counters (an operator who pauses for a second may restart from any counter).
        self._target = supervise(
            "target", target_id, decode_target, COUNTER_OF,
            lambda t: _beyond("target", t.tip_angle_rad, target_limit_rad),
            stale_after_s=1.0)
        # No counter supervision for e-stops: several nodes may send them, each with its own
        # counter, and a repeated or out-of-step e-stop must still stop (CRC still checked).
        self._estop = supervise("estop", estop_id, decode_estop, None,
                                lambda e: None, stale_after_s=1.0)
        self._command = supervise("command", command_id, decode_controller_command,
                                  COUNTER_OF, lambda c: None, stale_after_s=1.0)
        self._pending_target_rad: float | None = None
        self._pending_command: ControllerCommandKind | None = None
        self.estop_requested = False
        self.estop_source_node: int | None = None
        self.estops = EStopSupervisor(
            max_counter_step=max_counter_step, stale_after_s=estop_stale_after_s,
            maintained_nodes=(pendant_node_id,) if pendant_node_id else ())
        self._held_reading = _RELEASED_STALE  # `jog` while the deadman is held, and from which
        self._held_reading_of: Jog | None = None  # frame it was built

    @classmethod
    def from_config(cls, config: BusConfig) -> OperatorInput:
        """With `auth.enabled`, every operator node's key file is read and checked here
        (start-up): a missing or unprotected key raises `OperatorKeyError` naming the file."""
        ids = FrameIds(config)
        auth = None
        if config.auth.enabled:
            key_files = {config.pendant_node_id: (config.auth.key_file, "auth.key_file")}
            key_files.update({
                node: (path, f"auth.other_operator_key_files[{index}]")
                for index, (node, path) in enumerate(zip(
                    config.auth.other_operator_node_ids, config.auth.other_operator_key_files,
                    strict=True))})
            auth = FrameAuthenticator.from_key_files(
                key_files, config.auth.auth_id, (ids.jog, ids.target, ids.command, ids.estop),
                ids.estop, config.auth.freshness_window_s)
        return cls(ids.jog, ids.target, ids.estop, ids.command, auth=auth,
                   jog_rate_limit_rad_s=config.limits.jog_rate_limit_rad_s,
                   target_limit_rad=config.limits.target_limit_rad,
                   jog_stale_after_s=config.timing.jog_stale_after_s,
                   max_counter_step=config.timing.max_counter_step,
                   log_interval_s=config.timing.log_interval_s,
                   estop_stale_after_s=config.timing.estop_stale_after_s,
                   pendant_node_id=config.pendant_node_id)

    def receive_ids(self) -> Sequence[int]:
        ids = (self._estop.frame_id, self._jog.frame_id, self._target.frame_id,
               self._command.frame_id)
        return ids if self.auth is None else (*ids, self.auth.auth_id)

    def handle(self, msg: can.Message, now: float) -> bool:
        auth = self.auth
        if auth is not None:
            if msg.arbitration_id == auth.auth_id:  # the tag: act on the frame it is for
                verified = auth.verify(msg)
                return verified is not None and self._handle(verified, now)
            if auth.hold(msg):
                return False  # waits for its tag (counted by the authenticator)
        return self._handle(msg, now)

    def _handle(self, msg: can.Message, now: float) -> bool:
        frame_id = msg.arbitration_id
        if frame_id == self._estop.frame_id:
            estop = self._estop.handle(msg, now)
            if estop is not None:
                presses = self.estops.presses
                self.estops.handle(estop, msg, now)
                if self.estops.presses != presses:
                    self._latch_estop()
            return estop is not None
        if frame_id == self._target.frame_id:
            target = self._target.handle(msg, now)
            if target is not None:
                self._pending_target_rad = target.tip_angle_rad
            return target is not None
        if frame_id == self._command.frame_id:
            command = self._command.handle(msg, now)
            # NONE only keeps the counter in step; it must not cancel a pending RESET.
            if command is not None and command.command is not ControllerCommandKind.NONE:
                self._pending_command = command.command
                if self.auth is not None and command.command is ControllerCommandKind.RESET:
                    # Verified (under auth no command frame gets here without its tag): a
                    # keyless node can never sign its own release (drivers.estop).
                    self.estops.acknowledge_keyless(self.auth.keys)
            return command is not None
        return self._jog.handle(msg, now) is not None

    def jog(self, now: float) -> JogReading:
        # Asked every cycle while jog frames come at 50 Hz: the readings are immutable values,
        # so the released ones are constants and a held one is built once per frame.
        supervisor = self._jog
        latest, received_s = supervisor.latest, supervisor.last_valid_s
        # `freshness(now) is FRESH`, inline
        fresh = received_s is not None and not now - received_s > supervisor.stale_after_s
        if latest is None or not fresh or not latest.deadman:
            return _RELEASED_FRESH if fresh else _RELEASED_STALE
        if self._held_reading_of is not latest:
            self._held_reading = JogReading(latest.tip_angle_rate_rad_s, True, True)
            self._held_reading_of = latest
        return self._held_reading

    def take_target(self) -> float | None:
        """The newest absolute target (rad) received since the last call, once."""
        target, self._pending_target_rad = self._pending_target_rad, None
        return target

    def take_command(self) -> ControllerCommandKind | None:
        """The newest RESET / RUN / STOP received since the last call, once (never NONE).

        Called once per cycle: two commands within one cycle keep only the newer (the jog tool
        spaces its commands by a 20 ms frame period, longer than any loop period).
        """
        command, self._pending_command = self._pending_command, None
        return command

    def supervise_estop(self, now: float) -> None:
        """Once per cycle: the pendant's e-stop stream lost presses (`drivers.estop`)."""
        presses = self.estops.presses
        self.estops.supervise(now)
        if self.estops.presses != presses:
            self._latch_estop()

    def _latch_estop(self) -> None:
        self.estop_requested = True
        self.estop_source_node = self.estops.last_pressed_by

    @property
    def estop_presses(self) -> int:
        """Press events so far (stop frames, lost streams): the executive diffs it."""
        return self.estops.presses

    @property
    def estop_asserted(self) -> bool:
        """True while some node's e-stop is pressed: pressed, and no maintained release."""
        return bool(self.estops.pressed_by)

    @property
    def estop_pressed_by(self) -> list[int]:
        """Source nodes whose e-stop is pressed and not yet released, ascending."""
        return sorted(self.estops.pressed_by)

    def clear_estop(self) -> None:
        self.estop_requested = False
        self.estop_source_node = None

    def health(self, now: float) -> Health:
        """Freshness of the jog stream (stale is normal when nobody jogs) and all rejections."""
        return Health(self._jog.freshness(now), self._jog.last_valid_s,
                      self._jog.accepted + self._target.accepted + self._estop.accepted
                      + self._command.accepted,
                      self._rejections.counts(),
                      "estop pressed" if self.estop_asserted
                      else "estop requested" if self.estop_requested else "")


def _beyond(what: str, value: float, limit: float) -> str | None:
    return f"{what} {value:g} beyond +-{limit:g}" if outside(value, limit) else None
