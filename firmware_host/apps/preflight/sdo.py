"""The polite probe's CANopen part: expedited SDO uploads (reads), pure encode and decode.

`wirearm check --probe` reads, from each CiA 402 node, the device type 0x1000, the identity
0x1018:1-4, the error code 0x603F, the statusword 0x6041 and the position actual
value 0x6064: reads only, no NMT command, no
PDO, nothing that moves or enables a drive. Everything these objects hold fits 4 bytes, so an
expedited upload (CiA 301 7.2.4.3.6) is enough; a segmented answer is reported, not followed.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import can

from drivers.drives.cia402.codec import SDO_REQUEST_BASE, SDO_RESPONSE_BASE

SDO_UPLOAD_REQUEST = 0x40  # ccs 2: initiate upload
SDO_ABORT = 0x80
_SCS_UPLOAD = 0x40  # scs 2: initiate upload response (bits 7-5 = 010)
_EXPEDITED = 0x02
_SIZE_GIVEN = 0x01

# (index, subindex) read from each CiA 402 node, in this order.
PROBE_OBJECTS: tuple[tuple[int, int], ...] = (
    (0x1000, 0), (0x1018, 1), (0x1018, 2), (0x1018, 3), (0x1018, 4), (0x603F, 0), (0x6041, 0),
    (0x6064, 0))

ABORT_DESCRIPTIONS = {
    0x05040000: "SDO protocol timed out",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06090011: "sub-index does not exist",
    0x08000000: "general error",
    0x08000022: "data cannot be transferred because of the present device state",
}


def encode_upload_request(node_id: int, index: int, subindex: int) -> can.Message:
    """The 8-byte initiate-upload request to node `node_id` (COB-ID 0x600 + id)."""
    if not 1 <= node_id <= 127:
        raise ValueError(f"CANopen node id must be 1..127, got {node_id}")
    data = struct.pack("<BHB4x", SDO_UPLOAD_REQUEST, index, subindex)
    return can.Message(arbitration_id=SDO_REQUEST_BASE + node_id, is_extended_id=False,
                       data=data)


@dataclass(frozen=True)
class SdoAnswer:
    """One decoded SDO response: a value, an abort code, or a form we do not follow."""

    index: int
    subindex: int
    value: int | None = None
    abort_code: int | None = None
    unsupported: str = ""

    def describe(self) -> str:
        if self.value is not None:
            return f"0x{self.value:X}"
        if self.abort_code is not None:
            what = ABORT_DESCRIPTIONS.get(self.abort_code, "abort")
            return f"abort 0x{self.abort_code:08X} ({what})"
        return self.unsupported


def decode_upload_response(msg: can.Message) -> SdoAnswer | None:
    """The answer in an SDO response frame (COB-ID 0x580 + id), or None if it is not one."""
    data = bytes(msg.data)
    if not SDO_RESPONSE_BASE < msg.arbitration_id <= SDO_RESPONSE_BASE + 127 or len(data) != 8:
        return None
    command = data[0]
    index, subindex = struct.unpack_from("<HB", data, 1)
    if command == SDO_ABORT:
        return SdoAnswer(index, subindex, abort_code=struct.unpack_from("<I", data, 4)[0])
    if command & 0xE0 != _SCS_UPLOAD:
        return SdoAnswer(index, subindex, unsupported=f"command byte 0x{command:02X}")
    if not command & _EXPEDITED:
        return SdoAnswer(index, subindex, unsupported="segmented upload (not followed)")
    size = 4 - ((command >> 2) & 0x3) if command & _SIZE_GIVEN else 4
    return SdoAnswer(index, subindex, value=int.from_bytes(data[4:4 + size], "little"))


@dataclass
class NodeProbe:
    """What one CiA 402 node answered: per object, every answer (two = two nodes on one id)."""

    node_id: int
    answers: dict[tuple[int, int], list[SdoAnswer]] = field(default_factory=dict)
    asked: list[tuple[int, int]] = field(default_factory=list)
    send_error: str = ""  # the request could not be sent (no ACK, a full queue)

    def value(self, index: int, subindex: int = 0) -> int | None:
        answers = self.answers.get((index, subindex), [])
        return answers[0].value if answers else None

    @property
    def answered(self) -> bool:
        return any(self.answers.values())

    def duplicated(self) -> list[tuple[int, int]]:
        return [key for key, answers in self.answers.items() if len(answers) > 1]

    def unanswered(self) -> list[tuple[int, int]]:
        return [key for key in self.asked if not self.answers.get(key)]

    def failed(self) -> list[SdoAnswer]:
        return [a for answers in self.answers.values() for a in answers if a.value is None]
