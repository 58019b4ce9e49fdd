"""Authenticated operator frames (optional, off by default): a truncated HMAC as a second frame.

CRC + counter cannot tell the pendant from a forger: both are public. Where untrusted nodes may
appear on the bus, the pendant signs its jog, target, command and e-stop *release* frames, and
the controller acts on them only with a valid tag. Classic CAN has no room left in those
frames, so each one is followed by an Auth frame (`auth.auth_id`, 8 bytes):

    freshness u32 LE | tag 4 bytes = HMAC-SHA256(key, id u16 LE | dlc u8 | payload | freshness)[:4]

`freshness` is the sender's monotonic value: it starts at the sender's wall clock in ms (mod
2^32) and advances by at least 1 per signed frame, so it never repeats, not even across a
restart of the pendant. The controller accepts a node's tag only with a freshness after the last
one it accepted from that node (modulo 2^32, less than half the range ahead), and the first one
only from `freshness_window_s` before its own start-up clock: a frame recorded before the
controller started, or one already seen, is never accepted again (a replay). Each node has its
own key (hex, at least 16 bytes, a file only its user can read, checked at start-up): the
pendant's (`pendant_node_id`) is `auth.key_file`, further operator nodes' are
`auth.other_operator_key_files`. Any operator node's tag authenticates a jog, target or
command; an e-stop release only with the key of the node it names (`source_node`).

E-stop *presses* need no tag: any node may stop the arm, and a lost tag must never be a missed
e-stop. Python's `hmac` and `hashlib`; no home-made crypto. The 32-bit tag makes a blind forgery
succeed once in 4 * 10^9 tries, each one a frame on the bus (a 1 Mbit/s bus carries ~8,000 per
second: some six days of flooding, which the flood itself gives away).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import can

from drivers.errors import DriverError, FrameError
from drivers.wirearm_codec import decode_estop

TAG_BYTES = 4
MIN_KEY_BYTES = 16
_AUTH = struct.Struct("<I4s")
_HEADER = struct.Struct("<HB")
_MODULO = 1 << 32
_HALF = 1 << 31


class OperatorKeyError(DriverError, ValueError):
    """The key file is missing, unreadable, readable by others or not a key."""


def load_key(path: str | Path, setting: str = "auth.key_file") -> bytes:
    """The key in `path` (hex text). The file must be a regular file of the current user that
    nobody else can read or write (mode 0600 or 0400): a key others can read is no key.
    `setting` is the config key that named the file (in the errors)."""
    if not str(path):
        raise OperatorKeyError(f"{setting}: needed when auth.enabled")
    path = Path(path)
    try:
        info = path.stat()
    except OSError as err:
        raise OperatorKeyError(f"{setting} {path}: {err.strerror}") from err
    if not stat.S_ISREG(info.st_mode):
        raise OperatorKeyError(f"{setting} {path}: not a regular file")
    if info.st_mode & 0o077:
        raise OperatorKeyError(
            f"{setting} {path}: mode {stat.S_IMODE(info.st_mode):04o} lets others read "
            f"or write it; chmod 600 {path}")
    if hasattr(os, "getuid") and info.st_uid != os.getuid():
        raise OperatorKeyError(f"{setting} {path}: owned by uid {info.st_uid}, not by "
                               f"this user ({os.getuid()})")
    try:
        key = bytes.fromhex(path.read_text(encoding="ascii").strip())
    except (OSError, ValueError) as err:
        raise OperatorKeyError(f"{setting} {path}: not hex text ({err})") from err
    if len(key) < MIN_KEY_BYTES:
        raise OperatorKeyError(f"{setting} {path}: {len(key)} bytes, at least "
                               f"{MIN_KEY_BYTES} needed (e.g. `openssl rand -hex 32`)")
    return key


def frame_tag(key: bytes, frame_id: int, payload: bytes, freshness: int) -> bytes:
    """The truncated HMAC-SHA256 of one frame and its freshness value."""
    message = _HEADER.pack(frame_id, len(payload)) + payload + struct.pack("<I", freshness)
    return hmac.new(key, message, hashlib.sha256).digest()[:TAG_BYTES]


def parse_auth(auth: can.Message) -> tuple[int, bytes] | None:
    """(freshness, tag) of an Auth or DriveAuth frame, or None if it has not 8 bytes."""
    if len(auth.data) != _AUTH.size:
        return None
    freshness, tag = _AUTH.unpack(bytes(auth.data))
    return freshness, tag


def wall_clock_ms() -> int:
    return time.time_ns() // 1_000_000 % _MODULO


def freshness_floor(window_s: float, clock_ms: Callable[[], int] = wall_clock_ms) -> int:
    """The first freshness value a receiver starting now takes: its clock less the window
    (a sender starts its values at its wall clock in ms)."""
    return clock_ms() - round(window_s * 1e3)


def is_after(freshness: int, last: int) -> bool:
    """`freshness` comes after `last` (modulo 2^32: less than half the range ahead), so a
    replay, or a value from before the receiver's floor, is not."""
    return 0 < (freshness - last) % _MODULO < _HALF


class FrameSigner:
    """The sender's side: `signed(msg)` is [msg, its Auth frame]."""

    def __init__(self, key: bytes, auth_id: int, *,
                 start_freshness: int | None = None) -> None:
        self.key = key
        self.auth_id = auth_id
        self._freshness = (wall_clock_ms() if start_freshness is None
                           else start_freshness) % _MODULO

    def signed(self, msg: can.Message) -> list[can.Message]:
        freshness = self._freshness
        self._freshness = (freshness + 1) % _MODULO
        tag = frame_tag(self.key, msg.arbitration_id, bytes(msg.data), freshness)
        return [msg, can.Message(arbitration_id=self.auth_id, is_extended_id=False,
                                 data=_AUTH.pack(freshness, tag))]


class FrameAuthenticator:
    """The controller's side: holds protected frames until their Auth frame verifies them.

    `hold(msg)` says whether a frame must wait for a tag (every frame on a protected id except an
    e-stop press); `verify(auth_msg)` returns the held frame the tag is for, or None.
    """

    def __init__(self, keys: dict[int, bytes], auth_id: int, protected_ids: Iterable[int],
                 estop_id: int, *, freshness_floor: int) -> None:
        self.keys = dict(keys)
        self.auth_id = auth_id
        self.protected_ids = frozenset(protected_ids)
        self.estop_id = estop_id
        self._last: dict[int, int] = dict.fromkeys(self.keys, freshness_floor % _MODULO)
        self._held: dict[int, can.Message] = {}
        self.verified = 0
        self.rejected = 0  # Auth frames that verified nothing: bad tag, replay, nothing held
        self.unauthenticated = 0  # protected frames no valid tag followed (dropped on the next)

    @classmethod
    def from_key_file(cls, key_file: str | Path, node_id: int, auth_id: int,
                      protected_ids: Iterable[int], estop_id: int, freshness_window_s: float,
                      clock_ms: Callable[[], int] = wall_clock_ms) -> FrameAuthenticator:
        return cls.from_key_files({node_id: (key_file, "auth.key_file")}, auth_id,
                                  protected_ids, estop_id, freshness_window_s, clock_ms)

    @classmethod
    def from_key_files(cls, key_files: Mapping[int, tuple[str | Path, str]], auth_id: int,
                       protected_ids: Iterable[int], estop_id: int, freshness_window_s: float,
                       clock_ms: Callable[[], int] = wall_clock_ms) -> FrameAuthenticator:
        """One key per operator node: `key_files` maps its node id to (key file, the config
        key naming it); each file is checked (`load_key`) here, at start-up."""
        keys = {node: load_key(path, setting) for node, (path, setting) in key_files.items()}
        return cls(keys, auth_id, protected_ids, estop_id,
                   freshness_floor=freshness_floor(freshness_window_s, clock_ms))

    def hold(self, msg: can.Message) -> bool:
        """True if `msg` waits for its tag (kept, not acted on yet)."""
        frame_id = msg.arbitration_id
        if frame_id not in self.protected_ids:
            return False
        if frame_id == self.estop_id:
            try:
                if decode_estop(msg).stop:
                    return False  # a press stops without a tag
            except FrameError:
                return False  # the e-stop path counts the bad frame
        if frame_id in self._held:
            self.unauthenticated += 1  # the frame before it never got its tag
        self._held[frame_id] = msg
        return True

    def verify(self, auth: can.Message) -> can.Message | None:
        """The held frame this Auth frame authenticates (released from the hold), or None."""
        parsed = parse_auth(auth)
        if parsed is None:
            self.rejected += 1
            return None
        freshness, tag = parsed
        for node_id, key in self.keys.items():
            if not is_after(freshness, self._last[node_id]):
                continue  # replayed, or from before the controller's start-up window
            for frame_id, msg in self._held.items():
                if frame_id == self.estop_id and not self._released_by(msg, node_id):
                    continue  # a node's key releases only that node's own e-stop
                if hmac.compare_digest(tag, frame_tag(key, frame_id, bytes(msg.data),
                                                      freshness)):
                    del self._held[frame_id]
                    self._last[node_id] = freshness
                    self.verified += 1
                    return msg
        self.rejected += 1
        return None

    @staticmethod
    def _released_by(msg: can.Message, node_id: int) -> bool:
        try:
            return decode_estop(msg).source_node == node_id
        except FrameError:
            return False
