"""The compiled bit layouts against a bit-by-bit reference, for every layout (the plant's too)."""

from __future__ import annotations

import math
import random

import pytest

from drivers.crc import frame_crc
from drivers.errors import FrameEncodeError, FrameError
from drivers.health import RejectReason
from drivers.layout import (
    ALL_LAYOUTS,
    DRIVE_COMMAND,
    HEARTBEAT,
    TENSION,
    Layout,
    Signal,
    pack,
    pack_values,
    unpack,
    unpack_values,
)
from sim.truth import TRUTH_JOINTS, TRUTH_TENSION

LAYOUTS = [*ALL_LAYOUTS, TRUTH_JOINTS, TRUTH_TENSION]  # the plant's have 24-bit signals


def reference_bytes(layout: Layout, frame_id: int, raws: list[int]) -> bytes:
    """Each raw value written bit by bit (two's complement), then the CRC byte."""
    data = bytearray(layout.dlc)
    for sig, raw in zip(layout.signals, raws, strict=True):
        for bit in range(sig.length):
            if (raw >> bit) & 1:
                position = sig.start_bit + bit
                data[position // 8] |= 1 << (position % 8)
    if layout.protected:
        data[-1] = frame_crc(frame_id, bytes(data[:-1]))
    return bytes(data)


def random_raws(layout: Layout, rng: random.Random) -> list[int]:
    """Uniform raw values, each with a fair chance of an extreme (where signs go wrong)."""
    return [rng.choice([sig.raw_min, sig.raw_max, -1 if sig.signed else 0])
            if rng.random() < 0.3 else rng.randint(sig.raw_min, sig.raw_max)
            for sig in layout.signals]


def physical(layout: Layout, raws: list[int]) -> list[float]:
    # The decoder's own convention: raw / counts-per-unit for scaled signals, the int otherwise.
    return [raw / sig.per_unit if sig.scale != 1.0 else raw
            for sig, raw in zip(layout.signals, raws, strict=True)]


@pytest.mark.parametrize("layout", LAYOUTS, ids=[layout.name for layout in LAYOUTS])
@pytest.mark.parametrize("seed", range(3))
def test_compiled_layout_matches_the_bit_by_bit_reference(layout, seed):
    rng = random.Random(seed)
    frame_id = 0x123
    for _ in range(200):
        raws = random_raws(layout, rng)
        expected = reference_bytes(layout, frame_id, raws)
        values = physical(layout, raws)
        assert pack_values(layout, frame_id, values) == expected
        assert unpack_values(layout, frame_id, expected) == values
        assert unpack_values(layout, frame_id, bytearray(expected)) == values  # msg.data type
        names = [sig.name for sig in layout.signals]
        assert pack(layout, frame_id, dict(zip(names, values, strict=True))) == expected
        assert unpack(layout, frame_id, expected) == dict(zip(names, values, strict=True))


def random_layout(rng: random.Random) -> Layout:
    """Signals of random widths, signs and scales packed at random gaps into 1..8 bytes: whole
    and sub-byte fields (the struct decoder) as well as fields across bytes (the integer one)."""
    protected = rng.random() < 0.5
    payload_bits = 8 * rng.randint(1, 7 if protected else 8)
    signals: list[Signal] = []
    bit = 0
    while bit < payload_bits:
        bit += rng.choice([0, 0, 1, 3, 8 - bit % 8])
        length = rng.choice([1, 2, 4, 5, 8, 12, 16, 24, 32])
        if bit + length > payload_bits:
            break
        signals.append(Signal(f"s{len(signals)}", bit, length, signed=rng.random() < 0.5,
                              scale=rng.choice([1.0, 1e-3, 0.25])))
        bit += length
    if not signals:
        signals.append(Signal("s0", 0, 1))
    return Layout("Random", payload_bits // 8 + protected, tuple(signals), protected=protected)


def test_the_compiled_decoder_matches_the_reference_on_random_layouts():
    rng = random.Random(20261216)
    for _ in range(300):
        layout = random_layout(rng)
        for _ in range(5):
            raws = random_raws(layout, rng)
            data = reference_bytes(layout, 0x321, raws)
            assert unpack_values(layout, 0x321, data) == physical(layout, raws), layout
            assert pack_values(layout, 0x321, physical(layout, raws)) == data, layout


def test_the_compiled_encoder_fails_as_the_reference_does():
    rng = random.Random(20261217)
    for _ in range(300):
        layout = random_layout(rng)
        values: list[float] = physical(layout, random_raws(layout, rng))
        index = rng.randrange(len(values))
        values[index] = rng.choice([math.nan, math.inf, 1e30, -1e30, values[index] + 0.3])
        try:
            expected: bytes | str = layout.compiled.reference_pack(0x321, values)
        except FrameEncodeError as err:
            expected = str(err)
        try:
            got: bytes | str = pack_values(layout, 0x321, values)
        except FrameEncodeError as err:
            got = str(err)
        assert got == expected, layout


def test_unscaled_signals_decode_to_ints_and_scaled_ones_to_floats():
    data = pack_values(HEARTBEAT, 0x070, (4, 0x1234, 100000))
    values = unpack_values(HEARTBEAT, 0x070, data)
    assert values == [4, 0x1234, 100000]
    assert all(type(v) is int for v in values)
    assert type(unpack_values(TENSION, 0x041, pack_values(TENSION, 0x041, (2.5, 0, 1)))[0]) \
        is float


@pytest.mark.parametrize(("value", "message"), [
    (math.nan, "position_setpoint_rad = nan is not finite"),
    (math.inf, "position_setpoint_rad = inf is not finite"),
    (1e308, r"position_setpoint_rad = 1e\+308 rad out of range"),  # infinite once scaled
    (2148.0, r"position_setpoint_rad = 2148.0 rad out of range \[-2147.48, 2147.48\] rad"),
])
def test_encode_errors_name_the_signal_value_and_range(value, message):
    with pytest.raises(FrameEncodeError, match=message):
        pack_values(DRIVE_COMMAND, 0x021, (value, 0.0, 1, 0))


def test_a_value_for_a_later_signal_is_checked_too():
    with pytest.raises(FrameEncodeError, match=r"counter = 16 +out of range \[0, 15\]"):
        pack_values(DRIVE_COMMAND, 0x021, (0.0, 0.0, 1, 16))


def test_wrong_number_of_values_is_refused():
    with pytest.raises(ValueError, match="DriveCommand has 4 signals, got 3 values"):
        pack_values(DRIVE_COMMAND, 0x021, (0.0, 0.0, 1))


def test_decode_checks_dlc_then_crc():
    data = pack_values(TENSION, 0x041, (2.5, 0, 1))
    with pytest.raises(FrameError) as info:
        unpack_values(TENSION, 0x041, data[:-1])
    assert info.value.reason is RejectReason.WRONG_DLC
    with pytest.raises(FrameError) as info:
        unpack_values(TENSION, 0x042, data)
    assert info.value.reason is RejectReason.BAD_CRC


def test_a_signal_over_the_crc_byte_or_past_the_frame_is_a_layout_error():
    over_crc = Layout("Bad", 2, (Signal("x", 4, 8),), protected=True)
    with pytest.raises(ValueError, match=r"Bad.x: bits 4..11 outside the 8-bit payload"):
        pack_values(over_crc, 0x001, (0,))
    past_end = Layout("Long", 1, (Signal("y", 0, 9),), protected=False)
    with pytest.raises(ValueError, match=r"Long\.y: bits 0\.\.8 outside the 8-bit payload"):
        unpack_values(past_end, 0x001, b"\x00")
