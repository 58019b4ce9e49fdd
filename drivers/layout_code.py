"""Straight-line encode and decode functions built from a `drivers.layout.Layout`.

Every frame is encoded or decoded at the loop rate, on both ends of the bus, and a loop over
per-signal tuples costs about twice the arithmetic it does. So `CompiledLayout` has each
layout's `pack` and `unpack` written out as Python source from the layout table and compiled
once (the way `collections.namedtuple` builds its class). The fields come from one `struct`
call where every signal is a whole 8/16/32/64-bit field or lies inside one byte (all of ours),
else from the frame as one integer. The source depends on the layout only; the table-driven
`CompiledLayout.pack` stays the reference, and builds every encode error.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from drivers.crc import frame_crc, frame_intact
from drivers.errors import FrameError
from drivers.health import RejectReason

if TYPE_CHECKING:
    from drivers.layout import Layout

Unpack = Callable[[int, bytes | bytearray], list[float]]
Pack = Callable[[int, Sequence[float]], bytes]

_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}
_CRC_BYTES = tuple(bytes((value,)) for value in range(256))


def _fields(layout: Layout) -> dict[int, tuple[int, str]] | None:
    """Byte offset -> (size in bytes, struct code) of the byte-aligned fields holding every
    signal, or None if a signal fits no such field (it straddles bytes without being a whole
    8/16/32/64-bit field) or two fields would overlap."""
    fields: dict[int, tuple[int, str]] = {}
    for sig in layout.signals:
        offset, bit = divmod(sig.start_bit, 8)
        if bit == 0 and sig.length in _CODES:  # a whole field: struct sign-extends it
            code = _CODES[sig.length]
            field = (sig.length // 8, code if sig.signed else code.upper())
        elif bit + sig.length <= 8:  # inside one byte, which its neighbours may share
            field = (1, "B")
        else:
            return None
        if fields.setdefault(offset, field) != field:
            return None
    covered = [offset + index for offset, (size, _) in fields.items() for index in range(size)]
    return fields if len(set(covered)) == len(covered) else None


def _format(fields: dict[int, tuple[int, str]], size_bytes: int) -> str:
    """The struct format of `size_bytes` bytes: the fields, pad bytes in between."""
    fmt, offset = "<", 0
    while offset < size_bytes:
        size, code = fields.get(offset, (1, "x"))
        fmt, offset = fmt + code, offset + size
    return fmt


def _compile(source: list[str], name: str, layout: Layout,
             namespace: dict[str, object]) -> object:
    exec("\n".join(source), namespace)  # source built from the layout table only
    function = namespace[name]
    function.__qualname__ = f"CompiledLayout.{name}[{layout.name}]"  # type: ignore[attr-defined]
    return function


def compile_unpack(layout: Layout) -> Unpack:
    """`unpack(frame_id, data)`: the physical values in signal order (raw ints for scale-1
    signals), after the DLC and then the CRC check (`FrameError`)."""
    fields = _fields(layout)
    source = ["def unpack(frame_id, data):",
              f"    if len(data) != {layout.dlc}:",
              "        raise _dlc_error(data)"]
    if layout.protected:
        source += ["    if not _frame_intact(frame_id, data):",
                   "        raise _crc_error(frame_id, data)"]
    expressions = []
    for sig in layout.signals:
        sign = 1 << (sig.length - 1) if sig.signed else 0
        offset, bit = divmod(sig.start_bit, 8)
        if fields is None:
            raw = f"((word >> {sig.start_bit} & {(1 << sig.length) - 1}) ^ {sign}) - {sign}"
        elif fields[offset][0] * 8 == sig.length:
            raw = f"b{offset}"
        else:
            raw = f"b{offset} >> {bit} & {(1 << sig.length) - 1}" if bit else \
                f"b{offset} & {(1 << sig.length) - 1}"
            raw = f"(({raw}) ^ {sign}) - {sign}" if sign else raw
        expressions.append(f"({raw}) / {sig.per_unit!r}" if sig.scale != 1.0 else raw)
    unpacker = None
    if fields is None:
        source.append("    word = int.from_bytes(data, 'little')")
    elif fields:
        unpacker = struct.Struct(_format(fields, layout.dlc))
        names = ", ".join(f"b{offset}" for offset in sorted(fields))
        source.append(f"    {names}, = _fields.unpack(data)")
    source.append(f"    return [{', '.join(expressions)}]")
    return _compile(source, "unpack", layout, {  # type: ignore[return-value]
        "_frame_intact": frame_intact, "_fields": unpacker,
        "_dlc_error": lambda data: FrameError(
            RejectReason.WRONG_DLC, f"{layout.name} needs {layout.dlc} bytes, got {len(data)}"),
        "_crc_error": lambda frame_id, data: FrameError(
            RejectReason.BAD_CRC, f"{layout.name} crc 0x{data[-1]:02x}, expected "
                                  f"0x{frame_crc(frame_id, data[:-1]):02x}"),
    })


def compile_pack(layout: Layout, reference: Pack) -> Pack:
    """`pack(frame_id, values)`: the frame's bytes, CRC included. Values that do not fit
    (wrong count, not finite, out of range) go to `reference`, which raises the error naming
    the first signal at fault, exactly as it would have."""
    payload_bytes = layout.dlc - 1 if layout.protected else layout.dlc
    fields = _fields(layout)
    count = len(layout.signals)
    if count == 0:
        return reference
    raws = ", ".join(f"r{index}" for index in range(count))
    source = ["def pack(frame_id, values):",
              f"    if len(values) != {count}:",
              "        return _reference(frame_id, values)",
              f"    {', '.join(f'v{index}' for index in range(count))}, = values",
              "    try:",
              f"        {raws}, = {', '.join(f'round(v{index} * {sig.per_unit!r})' for index, sig in enumerate(layout.signals))},",  # noqa: E501
              "    except (ValueError, OverflowError):  # NaN, or infinite once scaled",
              "        return _reference(frame_id, values)",
              "    if not ({}):".format(" and ".join(
                  f"{sig.raw_min} <= r{index} <= {sig.raw_max}"
                  for index, sig in enumerate(layout.signals))),
              "        return _reference(frame_id, values)"]
    parts: dict[int, list[str]] = {}
    for index, sig in enumerate(layout.signals):
        offset, bit = divmod(sig.start_bit, 8)
        masked = f"(r{index} & {(1 << sig.length) - 1})" if sig.signed else f"r{index}"
        if fields is None:
            parts.setdefault(0, []).append(f"{masked} << {sig.start_bit}")
        elif fields[offset][0] * 8 == sig.length:
            parts.setdefault(offset, []).append(f"r{index}")  # struct checks the range again
        else:
            parts.setdefault(offset, []).append(f"{masked} << {bit}" if bit else masked)
    if fields is None:
        packer = None
        word = " | ".join(parts[0])
        source.append(f"    payload = ({word}).to_bytes({payload_bytes}, 'little')")
    else:
        packer = struct.Struct(_format(fields, payload_bytes))
        arguments = ", ".join(" | ".join(parts[offset]) for offset in sorted(parts))
        source.append(f"    payload = _fields.pack({arguments})")
    # The CRC byte from a table of the 256 one-byte strings, not a tuple and bytes per frame
    source.append("    return payload + _crc_byte[_frame_crc(frame_id, payload)]"
                  if layout.protected else "    return payload")
    return _compile(source, "pack", layout, {  # type: ignore[return-value]
        "_reference": reference, "_fields": packer, "_frame_crc": frame_crc,
        "_crc_byte": _CRC_BYTES})
