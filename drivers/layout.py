"""Bit layouts of the wirearm frames: the one table that the codec, the DBC and the docs share.

Every signal is little endian (DBC `@1`, Intel), `start_bit` counts from bit 0 of byte 0, and the
physical value is `raw * scale`. A protected layout ends in a CRC-8 byte over the frame ID and the
payload before it (see `drivers.crc`); its rolling counter is the signal named `counter`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from drivers.crc import frame_crc
from drivers.errors import FrameEncodeError
from drivers.layout_code import Pack, Unpack, compile_pack, compile_unpack


@dataclass(frozen=True)
class Signal:
    name: str
    start_bit: int
    length: int
    signed: bool = False
    scale: float = 1.0
    unit: str = ""

    # Cached: `CompiledLayout` and the DBC rendering read them for every signal.
    @functools.cached_property
    def per_unit(self) -> float:
        """Raw counts per physical unit. Dividing by an exact 10**n (not multiplying by an
        inexact 1e-n) makes decode(0x0004F588) exactly 3.25, not 3.2500000000000004."""
        inverse = 1.0 / self.scale
        return float(round(inverse)) if abs(inverse - round(inverse)) < 1e-9 else inverse

    @functools.cached_property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @functools.cached_property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1


@dataclass(frozen=True)
class Layout:
    """One frame type: its name, data length and signals (CRC excluded)."""

    name: str
    dlc: int
    signals: tuple[Signal, ...]
    protected: bool  # last byte is the CRC-8
    doc: str = ""

    @functools.cached_property
    def compiled(self) -> CompiledLayout:
        """Shifts, masks and scales as flat tuples, built on first use (see `CompiledLayout`)."""
        return CompiledLayout(self)

    def signal(self, name: str) -> Signal:
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise KeyError(name)


CRC_SIGNAL_NAME = "crc"


class CompiledLayout:
    """A layout turned once into what the loop's encode and decode run for every frame.

    The codec runs for every frame at the loop rate (on both ends of the bus), so the field
    arithmetic is not done through `Signal` attributes and a dict per frame: `pack` and
    `unpack` are straight-line code built from the layout (`drivers.layout_code`), and
    `reference_pack` the same encode from flat per-signal tuples (shift, mask, scale, range).
    Values are in signal order.
    """

    __slots__ = ("_encode", "_payload_bytes", "_protected", "layout", "pack", "unpack")

    def __init__(self, layout: Layout) -> None:
        payload_bits = 8 * (layout.dlc - 1 if layout.protected else layout.dlc)
        for sig in layout.signals:
            if sig.length < 1 or sig.start_bit < 0 or sig.start_bit + sig.length > payload_bits:
                raise ValueError(f"{layout.name}.{sig.name}: bits {sig.start_bit}.."
                                 f"{sig.start_bit + sig.length - 1} outside the "
                                 f"{payload_bits}-bit payload")
        self.layout = layout
        self._protected = layout.protected
        self._payload_bytes = payload_bits // 8
        # (raw counts per unit, raw min, raw max, mask, shift) per signal
        self._encode = tuple(
            (sig.per_unit, sig.raw_min, sig.raw_max, (1 << sig.length) - 1, sig.start_bit)
            for sig in layout.signals)
        # unpack(frame_id, data): the physical values in signal order (raw ints for scale-1
        # signals), after the DLC and CRC checks (FrameError).
        self.unpack: Unpack = compile_unpack(layout)
        # pack(frame_id, values): `reference_pack`, written out for this layout.
        self.pack: Pack = compile_pack(layout, self.reference_pack)

    def reference_pack(self, frame_id: int, values: Sequence[float]) -> bytes:
        """Physical `values` (one per signal, in order) as the frame's bytes, CRC included;
        `FrameEncodeError` naming the first signal that does not fit."""
        if len(values) != len(self._encode):
            raise ValueError(f"{self.layout.name} has {len(self._encode)} signals, "
                             f"got {len(values)} values")
        word = 0
        for index, (per_unit, raw_min, raw_max, mask, shift) in enumerate(self._encode):
            value = values[index]
            try:
                raw = round(value * per_unit)
            except (ValueError, OverflowError):  # NaN, or infinite once scaled
                raise _encode_error(self.layout.signals[index], value) from None
            if raw < raw_min or raw > raw_max:
                raise _encode_error(self.layout.signals[index], value)
            word |= (raw & mask) << shift
        payload = word.to_bytes(self._payload_bytes, "little")
        if self._protected:
            return payload + bytes((frame_crc(frame_id, payload),))
        return payload


def _encode_error(sig: Signal, value: float) -> FrameEncodeError:
    if not math.isfinite(value):
        return FrameEncodeError(f"{sig.name} = {value!r} is not finite")
    low, high = sig.raw_min * sig.scale, sig.raw_max * sig.scale
    return FrameEncodeError(
        f"{sig.name} = {value!r} {sig.unit} out of range [{low:g}, {high:g}] {sig.unit}")


def pack_values(layout: Layout, frame_id: int, values: Sequence[float]) -> bytes:
    """Encode physical `values` in signal order into the frame's bytes, CRC included."""
    return layout.compiled.pack(frame_id, values)


def unpack_values(layout: Layout, frame_id: int, data: bytes | bytearray) -> list[float]:
    """Decode bytes into physical values in signal order, checking DLC and CRC."""
    return layout.compiled.unpack(frame_id, data)


def pack(layout: Layout, frame_id: int, values: Mapping[str, float]) -> bytes:
    """Encode physical `values` (one per signal, by name) into the frame's bytes, CRC included."""
    return layout.compiled.pack(frame_id, [values[sig.name] for sig in layout.signals])


def unpack(layout: Layout, frame_id: int, data: bytes) -> dict[str, float]:
    """Decode bytes into physical values by name (raw ints for scale-1 signals), checking DLC
    and CRC."""
    values = layout.compiled.unpack(frame_id, data)
    return {sig.name: value for sig, value in zip(layout.signals, values, strict=True)}


def _i(name: str, start: int, length: int, scale: float, unit: str) -> Signal:
    """A signed, scaled physical signal."""
    return Signal(name, start, length, signed=True, scale=scale, unit=unit)


def _u(name: str, start: int, length: int) -> Signal:
    """An unsigned raw integer signal (enums, flags, counters)."""
    return Signal(name, start, length)


DRIVE_COMMAND = Layout("DriveCommand", 8, (
    _i("position_setpoint_rad", 0, 32, 1e-6, "rad"),
    _i("velocity_ff_rad_s", 32, 16, 1e-3, "rad/s"),
    _u("control", 48, 2),  # DriveControl
    _u("counter", 52, 4),
), protected=True, doc="controller -> drive: pulley position setpoint, feedforward, control")

DRIVE_STATUS = Layout("DriveStatus", 8, (
    # 26 + 14 bits leave the CRC byte (10 urad, below one encoder count; 4 mrad/s): the
    # status a forger would spoof is protected like every other sensor frame.
    _i("position_rad", 0, 26, 1e-5, "rad"),
    _i("velocity_rad_s", 26, 14, 4e-3, "rad/s"),
    _u("state", 40, 2),  # DriveState
    _u("faults", 42, 6),  # DriveFault bits
    _u("accepted_counter", 48, 4),
    _u("counter", 52, 4),
), protected=True, doc="drive -> controller: measured pulley angle, speed, state, faults")

TENSION = Layout("Tension", 6, (
    _i("tension_n", 0, 32, 1e-5, "N"),
    _u("flags", 32, 4),  # TensionFlag bits
    _u("counter", 36, 4),
), protected=True, doc="load cell -> controller: wire tension at 10 uN resolution")

JOG = Layout("Jog", 4, (
    _i("tip_angle_rate_rad_s", 0, 16, 1e-4, "rad/s"),
    _u("deadman", 16, 1),
    _u("counter", 20, 4),
), protected=True, doc="operator -> controller: tip-angle rate while the deadman is held")

TARGET = Layout("Target", 6, (
    _i("tip_angle_rad", 0, 32, 1e-6, "rad"),
    _u("counter", 36, 4),
), protected=True, doc="operator -> controller: absolute tip-angle target")

CONTROLLER_COMMAND = Layout("ControllerCommand", 3, (
    _u("command", 0, 8),  # ControllerCommandKind; 8 bits leave room for more commands
    _u("counter", 12, 4),
), protected=True, doc="operator -> controller: state machine command (reset, run, stop)")

ESTOP = Layout("EStop", 3, (
    _u("source_node", 0, 8),
    _u("stop", 8, 1),
    _u("counter", 12, 4),
), protected=True, doc="anyone -> everyone: emergency stop (highest priority)")

HEARTBEAT = Layout("Heartbeat", 7, (
    _u("state", 0, 8),  # HeartbeatState
    _u("fault_code", 8, 16),
    _u("cycle_counter", 24, 32),
), protected=False, doc="controller -> everyone: state, fault code, cycle counter (10 Hz)")

TRUTH_TIP_ANGLE = Layout("TruthTipAngle", 8, (
    _i("tip_angle_rad", 0, 32, 1e-6, "rad"),
    _u("step", 32, 32),
), protected=False, doc="simulated plant only (debug range): true tip angle and sim step")

TRUTH_TIP_POSITION = Layout("TruthTipPosition", 8, (
    _i("tip_x_m", 0, 32, 1e-6, "m"),
    _i("tip_y_m", 32, 32, 1e-6, "m"),
), protected=False, doc="simulated plant only (debug range): true tip position")

# The tag frame of authenticated frames (drivers.operator_auth, drivers.command_auth), only on
# the bus while `auth.enabled`: the operator's Auth and each wirearm drive's DriveAuth. Its
# bytes are built with `struct` there (an HMAC is no signal); this layout describes them for
# the DBC. Not in ALL_LAYOUTS: no codec function encodes it.
AUTH = Layout("Auth", 8, (
    _u("freshness", 0, 32),
    _u("tag", 32, 32),
), protected=False, doc="the frame before it, authenticated: sender's monotonic freshness "
                        "value and HMAC-SHA256(key, id | dlc | payload | freshness)[:4]")

ALL_LAYOUTS: tuple[Layout, ...] = (
    ESTOP, DRIVE_COMMAND, JOG, TARGET, CONTROLLER_COMMAND, TENSION, DRIVE_STATUS, HEARTBEAT,
    TRUTH_TIP_ANGLE, TRUTH_TIP_POSITION,
)
