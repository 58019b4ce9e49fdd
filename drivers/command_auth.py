"""Authenticated drive commands (wirearm protocol, while `auth.enabled`): the drive's side.

A DriveCommand's CRC-8 and 4-bit counter stop corruption, not a node that sends frames of its
own: one random 8-byte frame in 256 x 8 passes both (issue 17's bus-attack run: a garbage frame
on drive 2's command id set a 1,377 rad setpoint and the drive latched FOLLOWING_ERROR). So
while authentication is on, the controller follows every DriveCommand to a wirearm drive with
a DriveAuth frame (`auth.drive_auth_base` + node id, the operator Auth frame's format:
freshness u32 LE | HMAC-SHA256(key, id | dlc | payload | freshness)[:4], `FrameSigner`), keyed
with that drive's own key (`auth.drive_key_files`), and the drive acts on a command only once
its tag verifies with a freshness after the last one it accepted.

`CommandVerifier` is that check for a drive's firmware (the simulated drive uses it): commands
that passed their CRC wait (the newest `MAX_HELD`, so one forged frame between a command and its
tag does not cost the real command) until a DriveAuth frame names one of them. The first
freshness is accepted only from `freshness_floor` on: the controller starts its values at its
wall clock in ms, so a drive that knows the time (or keeps its last value across power-up)
never takes a command recorded before. Third-party drives (CiA 402, ODrive) verify nothing:
see docs/safety.md for what protects them.
"""

from __future__ import annotations

import hmac

import can

from drivers.operator_auth import frame_tag, is_after, parse_auth

MAX_HELD = 4


class CommandVerifier:
    """One drive's check of its signed commands: `hold(command)`, then `verify(auth)`."""

    def __init__(self, key: bytes, *, freshness_floor: int) -> None:
        self._key = key
        self._last = freshness_floor  # `is_after` compares modulo 2^32
        self._held: list[can.Message] = []
        self.verified = 0
        self.rejected = 0  # DriveAuth frames that verified nothing: bad tag, replay, none held
        self.unauthenticated = 0  # commands pushed out of the hold without a valid tag

    def hold(self, command: can.Message) -> None:
        """A command frame (its CRC already checked) that waits for its tag."""
        held = self._held
        held.append(command)
        if len(held) > MAX_HELD:
            del held[0]
            self.unauthenticated += 1

    def verify(self, auth: can.Message) -> can.Message | None:
        """The held command this DriveAuth frame authenticates (and the hold emptied: older
        commands are superseded by a newer verified one), or None."""
        parsed = parse_auth(auth)
        if parsed is not None:
            freshness, tag = parsed
            if is_after(freshness, self._last):
                for index in range(len(self._held) - 1, -1, -1):  # the newest first
                    command = self._held[index]
                    if hmac.compare_digest(tag, frame_tag(self._key, command.arbitration_id,
                                                          bytes(command.data), freshness)):
                        self.unauthenticated += len(self._held) - 1
                        self._held.clear()
                        self._last = freshness
                        self.verified += 1
                        return command
        self.rejected += 1
        return None
