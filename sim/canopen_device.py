"""A CiA 301 slave on the plant's clock around canopen's `LocalNode`, that no frame can crash.

canopen gives the object dictionary (from the EDS), the SDO server, the heartbeat producer
and the EMCY producer. `sim.canopen_network.SimNetwork` makes them deterministic (frames they
send go to an outbox, periodic sends run on plant time). `CanopenSlave` adds what CiA 301
leaves to the device and canopen's `LocalNode` does not do: NMT (boot-up after every reset,
communication parameters restored by reset communication, everything by reset node, no SDO or
PDO in STOPPED), PDOs from the mapping in the object dictionary (synchronous RPDOs applied at SYNC,
event-driven ones on arrival, TPDOs of types 0, 1-240, 254/255 with inhibit time and event
timer), mapping and COB-ID writes validated with the CiA 301 abort codes, and the reaction to
frames it cannot use: counted in `rejections` (by reason), answered as a device would (SDO
abort, EMCY 0x8210 for a short RPDO, otherwise ignored), never raised. An exception that still
escapes the device's own code is caught at `handle`/`advance`, counted in `internal_errors`
(the fuzz tests require 0) and the frame is dropped: the plant keeps running.

The application (`sim.cia402_slave`) overrides the hooks `_after_write`, `_on_sync_app`,
`_on_stopped` and `_reset_application`.
"""

from __future__ import annotations

import collections
import logging
import struct
from pathlib import Path

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError

from sim.canopen_network import (
    INVALID,
    RPDO_COMM,
    RPDO_MAP,
    TPDO_COMM,
    TPDO_MAP,
    Pdo,
    SimNetwork,
    check_communication_write,
    mapping_entry_problem,
)

log = logging.getLogger("sim.canopen")

NMT_ID, SYNC_DEFAULT_ID = 0x000, 0x080
SDO_REQUEST_BASE, HEARTBEAT_BASE = 0x600, 0x700
ABORT_COMMAND_SPECIFIER = 0x05040001
EMCY_PDO_LENGTH = 0x8210  # PDO not processed: shorter than its mapping
EMCY_PDO_LENGTH_EXCEEDED = 0x8220  # processed, the extra bytes ignored
ERROR_REGISTER_COMMUNICATION = 0x10
_NMT_COMMANDS = {0x01: "OPERATIONAL", 0x02: "STOPPED", 0x80: "PRE-OPERATIONAL"}
_RESET_NODE, _RESET_COMMUNICATION = 0x81, 0x82


class CanopenSlave:
    """NMT, SDO, SYNC and PDOs of one CiA 301 node (the application overrides the hooks)."""

    def __init__(self, node_id: int, eds_path: Path, start_s: float = 0.0) -> None:
        self.node_id = node_id
        self.network = SimNetwork()
        self.network.now_s = start_s
        self.node = canopen.LocalNode(node_id, str(eds_path))
        self.network.add_node(self.node)
        self.node.sdo._index, self.node.sdo._subindex = 0, 0  # an abort before any request
        self.node.add_write_callback(self._check_communication_write)  # type: ignore[no-untyped-call]
        self.rejections: collections.Counter[str] = collections.Counter()
        self.internal_errors = 0
        self._pdos: tuple[list[Pdo], list[Pdo]] | None = None  # (RPDOs, TPDOs), lazily
        self._pending_rpdo: dict[int, bytes] = {}
        self._rpdo_received_s: dict[int, float] = {}
        self._tpdo_sent: dict[int, tuple[bytes, float]] = {}
        self._comm_errors: set[int] = set()
        self._sync_count = 0
        self._sdo_transfer: str | None = None  # a segmented transfer in progress
        self.syncs = 0
        # Power-up: boot-up message, then pre-operational (canopen starts the heartbeat here
        # if 0x1017 is already non-zero).
        self.network.send_message(HEARTBEAT_BASE + node_id, bytes((0,)))
        self.node.nmt.state = "PRE-OPERATIONAL"

    # -- object dictionary ----------------------------------------------------------------------
    def _data(self, index: int, subindex: int = 0) -> bytes:
        """What the object holds, without the read callbacks (they model what a master sees)."""
        stored = self.node.data_store.get(index)
        if stored is not None and subindex in stored:
            return stored[subindex]
        return self.node.get_data(index, subindex)

    def _u(self, index: int, subindex: int = 0) -> int:
        return int.from_bytes(self._data(index, subindex), "little", signed=False)

    def _i(self, index: int, subindex: int = 0) -> int:
        return int.from_bytes(self._data(index, subindex), "little", signed=True)

    def _store(self, index: int, fmt: str, value: int) -> None:
        """Write a device-owned value (no callbacks: the device itself is not a client)."""
        self.node.data_store.setdefault(index, {})[0] = struct.pack(fmt, value)

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    # -- PDO configuration ----------------------------------------------------------------------
    @property
    def pdos(self) -> tuple[list[Pdo], list[Pdo]]:
        if self._pdos is None:
            self._pdos = (self._read_pdos(RPDO_COMM, RPDO_MAP),
                          self._read_pdos(TPDO_COMM, TPDO_MAP))
        return self._pdos

    def _read_pdos(self, comm_base: int, map_base: int) -> list[Pdo]:
        found = []
        for number in range(512):
            comm = self.node.object_dictionary.get(comm_base + number)
            if comm is None:
                break
            cob_id = self._u(comm_base + number, 1)
            if cob_id & INVALID:
                continue
            entries = self._mapping(map_base + number, receive=comm_base == RPDO_COMM)
            if entries is None:
                self.rejections["PDO mapping unusable"] += 1
                continue
            extra = {sub: self._u(comm_base + number, sub) if sub in comm else 0 for sub in (3, 5)}
            found.append(Pdo(number, cob_id & 0x7FF, self._u(comm_base + number, 2),
                             extra[5], extra[3], entries))
        return found

    def _mapping(self, map_index: int, *, receive: bool) -> tuple[tuple[int, int, int], ...] | None:
        entries = []
        for sub in range(1, self._u(map_index, 0) + 1):
            entry = self._u(map_index, sub)
            if self._entry_problem(entry, receive) is not None:
                return None  # an EDS default the device cannot map: the PDO is not used
            entries.append((entry >> 16, (entry >> 8) & 0xFF, (entry & 0xFF) // 8))
        return tuple(entries)

    def _entry_problem(self, entry: int, receive: bool) -> str | None:
        return mapping_entry_problem(self.node, entry, receive=receive)

    def _check_communication_write(self, index: int, subindex: int, od: object,
                                   data: bytes) -> None:
        del od
        if 0x1005 <= index < 0x1C00:
            check_communication_write(self.node, index, subindex, int.from_bytes(data, "little"))
            self._pdos = None  # re-read at the next use (the write is stored after this check)

    # -- receive --------------------------------------------------------------------------------
    def receive_ids(self) -> set[int]:
        ids = {NMT_ID, SDO_REQUEST_BASE + self.node_id}
        try:
            ids.add(self._sync_id())
            ids.update(pdo.cob_id for pdo in self.pdos[0])
        except Exception:  # the plant asks before every frame: it must get an answer
            self.internal_errors += 1
            log.exception("node %d: receive ids", self.node_id)
        return ids

    def _sync_id(self) -> int:
        if 0x1005 not in self.node.object_dictionary:
            return SYNC_DEFAULT_ID
        return self._u(0x1005) & 0x7FF

    def handle(self, msg: can.Message, now_s: float) -> bool:
        """One frame at now_s; True if this node used it. Never raises."""
        self.network.now_s = now_s
        try:
            return self._handle(msg, now_s)
        except Exception:  # a bug, not a frame: keep the device running, count it
            self.internal_errors += 1
            log.exception("node %d: frame 0x%03x dropped", self.node_id, msg.arbitration_id)
            return False

    def _handle(self, msg: can.Message, now_s: float) -> bool:
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return False
        frame_id, data = msg.arbitration_id, bytes(msg.data)
        if frame_id == NMT_ID:
            return self._on_nmt(data, now_s)
        if self.nmt_state == "STOPPED":
            return False  # only NMT (and our heartbeat) in STOPPED
        if frame_id == self._sync_id():
            if len(data) > 1:
                return self._reject("SYNC length")
            self._on_sync(now_s)
            return True
        if frame_id == SDO_REQUEST_BASE + self.node_id:
            if len(data) != 8:
                return self._reject("SDO request length")
            self._on_sdo_request(data)
            self._after_write(now_s)
            return True
        for pdo in self.pdos[0]:
            if frame_id == pdo.cob_id:
                return self._on_rpdo(pdo, data, now_s)
        return False

    def _on_sdo_request(self, data: bytes) -> None:
        """canopen's SDO server, with the sequence checks it leaves out: a segment outside a
        segmented transfer and block transfers (not offered) are aborted here."""
        ccs, server = data[0] & 0xE0, self.node.sdo
        segment = {0x00: "download", 0x60: "upload"}.get(ccs)
        if ccs in (0xA0, 0xC0) or (segment is not None and self._sdo_transfer != segment):
            self._sdo_transfer = None
            self.rejections["SDO out of sequence or block transfer"] += 1
            index, subindex = struct.unpack_from("<HB", data, 1)
            server._index, server._subindex = index, subindex
            server.abort(ABORT_COMMAND_SPECIFIER)  # type: ignore[no-untyped-call]
            return
        if ccs in (0x20, 0x40):
            server._buffer = None
        server.on_request(self.sdo_request_id, bytearray(data), 0.0)  # type: ignore[no-untyped-call]
        answer = self.network.outbox[-1].data if self.network.outbox else b""
        if len(answer) == 8 and answer[0] == 0x80:  # the server refused: count why
            self.rejections[f"SDO abort 0x{int.from_bytes(answer[4:], 'little'):08X}"] += 1
        if ccs == 0x20:
            self._sdo_transfer = None if data[0] & 0x02 else "download"
        elif ccs == 0x40:
            self._sdo_transfer = "upload" if server._buffer else None
        elif (segment == "download" and data[0] & 0x01) or (
                segment == "upload" and not server._buffer) or ccs == 0x80:
            self._sdo_transfer = None

    @property
    def sdo_request_id(self) -> int:
        return SDO_REQUEST_BASE + self.node_id

    def _reject(self, reason: str) -> bool:
        self.rejections[reason] += 1
        return False

    def _on_nmt(self, data: bytes, now_s: float) -> bool:
        if len(data) != 2:
            return self._reject("NMT length")
        command, node = data
        if node not in (0, self.node_id):
            return False
        if command in (_RESET_NODE, _RESET_COMMUNICATION):
            self._reset(application=command == _RESET_NODE, now_s=now_s)
            return True
        state = _NMT_COMMANDS.get(command)
        if state is None:
            return self._reject("NMT command")
        was_operational = self.operational
        self.node.nmt.state = state
        if state == "STOPPED":
            self._pending_rpdo = {}
            self._on_stopped(now_s)
        if self.operational and not was_operational:
            self._tpdo_sent = {}  # event-driven TPDOs go out once on entering OPERATIONAL
            self._rpdo_received_s = {}
        return True

    def _reset(self, *, application: bool, now_s: float) -> None:
        """NMT reset: defaults back (all of them, or the communication area 0x1000-0x1FFF),
        boot-up message, pre-operational with the default heartbeat."""
        store = self.node.data_store
        for index in list(store):
            if application or 0x1000 <= index <= 0x1FFF:
                del store[index]
        self._pdos = None
        self._pending_rpdo, self._rpdo_received_s, self._tpdo_sent = {}, {}, {}
        self._comm_errors = set()
        self._reset_application(now_s, node=application)
        self.node.nmt.state = "INITIALISING"  # canopen's slave sends the boot-up message
        self.node.nmt.state = "PRE-OPERATIONAL"  # and (re)starts the heartbeat from 0x1017

    def _on_rpdo(self, pdo: Pdo, data: bytes, now_s: float) -> bool:
        if not self.operational:
            return self._reject("PDO outside OPERATIONAL")
        if len(data) < pdo.size:
            self._comm_error(EMCY_PDO_LENGTH)
            return self._reject("RPDO shorter than its mapping")
        if len(data) > pdo.size:
            self._comm_error(EMCY_PDO_LENGTH_EXCEEDED)
            self.rejections["RPDO longer than its mapping"] += 1
        else:
            self._comm_ok()
        self._rpdo_received_s[pdo.number] = now_s
        if pdo.synchronous:
            self._pending_rpdo[pdo.number] = data
        else:
            self._apply_rpdo(pdo, data)
            self._after_write(now_s)
        return True

    def _apply_rpdo(self, pdo: Pdo, data: bytes) -> None:
        offset = 0
        for index, subindex, size in pdo.entries:
            try:
                self.node.set_data(index, subindex, data[offset:offset + size])
            except SdoAbortedError:  # e.g. a mode the drive does not have: that entry only
                self.rejections[f"RPDO value refused 0x{index:04X}"] += 1
            offset += size

    def _comm_error(self, code: int) -> None:
        """A communication error's EMCY, once when it starts (error register bit 4)."""
        if code in self._comm_errors:
            return
        self._comm_errors.add(code)
        register = self._u(0x1001) | ERROR_REGISTER_COMMUNICATION | 0x01
        self._store(0x1001, "<B", register)
        self.node.emcy.send(code, register)

    def _comm_ok(self) -> None:
        if not self._comm_errors:
            return
        self._comm_errors = set()
        register = self._u(0x1001) & ~ERROR_REGISTER_COMMUNICATION
        if register == 0x01 and not self._application_error():
            register = 0
        self._store(0x1001, "<B", register)
        if register == 0:
            self.node.emcy.reset()

    def _on_sync(self, now_s: float) -> None:
        self.syncs += 1
        self._sync_count += 1
        if self.operational:
            pending, self._pending_rpdo = self._pending_rpdo, {}
            rpdos = {pdo.number: pdo for pdo in self.pdos[0]}
            for number, data in sorted(pending.items()):
                if number in rpdos:
                    self._apply_rpdo(rpdos[number], data)
            if pending:
                self._after_write(now_s)
        self._on_sync_app(now_s)
        if not self.operational:
            return
        for pdo in self.pdos[1]:
            kind = pdo.transmission_type
            if not pdo.entries:
                continue  # nothing mapped: nothing to send
            if kind == 0 or (1 <= kind <= 240 and self._sync_count % kind == 0):
                self._send_tpdo(pdo, now_s, only_if_changed=kind == 0)

    # -- transmit -------------------------------------------------------------------------------
    def _send_tpdo(self, pdo: Pdo, now_s: float, *, only_if_changed: bool) -> None:
        try:
            data = b"".join(self.node.get_data(i, s) for i, s, _ in pdo.entries)
        except SdoAbortedError:
            self.rejections["TPDO object unreadable"] += 1
            return
        last = self._tpdo_sent.get(pdo.number)
        if only_if_changed and last is not None and last[0] == data:
            return
        self._tpdo_sent[pdo.number] = (data, now_s)
        self.network.send_message(pdo.cob_id, data)

    def _event_tpdos(self, now_s: float) -> None:
        """TPDOs of types 254/255: on a change of their data (not within the inhibit time),
        and every event timer period."""
        for pdo in self.pdos[1]:
            if pdo.synchronous or not pdo.entries:
                continue
            last = self._tpdo_sent.get(pdo.number)
            if last is None:
                self._send_tpdo(pdo, now_s, only_if_changed=False)
                continue
            age_s = now_s - last[1]
            if pdo.event_timer_ms and age_s >= pdo.event_timer_ms * 1e-3 - 1e-9:
                self._send_tpdo(pdo, now_s, only_if_changed=False)
            elif age_s >= pdo.inhibit_100us * 1e-4 - 1e-9:
                self._send_tpdo(pdo, now_s, only_if_changed=True)

    def outgoing(self, now_s: float) -> list[can.Message]:
        """Everything the node sent since the last call (SDO, TPDO, EMCY) and heartbeats due."""
        try:
            self.network.now_s = now_s
            if self.operational:
                self._event_tpdos(now_s)
        except Exception:
            self.internal_errors += 1
            log.exception("node %d: event TPDOs", self.node_id)
        return self.network.take(now_s)

    def rpdo_deadline_missed(self, now_s: float) -> bool:
        """An RPDO with deadline monitoring (event timer, 0x1400:05) received once in this
        OPERATIONAL phase and not again within it."""
        if not self.operational:
            return False
        for pdo in self.pdos[0]:
            last_s = self._rpdo_received_s.get(pdo.number)
            if pdo.event_timer_ms and last_s is not None and (
                    now_s - last_s > pdo.event_timer_ms * 1e-3):
                return True
        return False

    # -- application hooks ----------------------------------------------------------------------
    def _after_write(self, now_s: float) -> None:
        """After an SDO request or an RPDO was applied (act on what was written)."""

    def _on_sync_app(self, now_s: float) -> None:
        """At each SYNC (PRE-OPERATIONAL or OPERATIONAL), after the synchronous RPDOs."""

    def _on_stopped(self, now_s: float) -> None:
        """NMT STOPPED: the master can no longer reach the application."""

    def _reset_application(self, now_s: float, *, node: bool) -> None:
        """NMT reset node (`node`) or reset communication, before the boot-up message."""

    def _application_error(self) -> bool:
        """Whether the application has an error of its own (keeps the error register)."""
        return False
