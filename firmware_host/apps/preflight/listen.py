"""The bus side of `wirearm check`: listen for a window, and the polite probe (SDO reads).

Frames are stamped with `msg.timestamp` when the interface gives one (socketcan: the kernel's
receive time, so a stall of this process does not distort the periods it measures), else with
`clock()` at receipt; the probe's timeouts are real time. Nothing is sent except SDO upload
requests to configured CiA 402 nodes and DISABLE commands to configured drives of our own
protocol (a disabled drive stays disabled: no enable, no setpoint, no motion).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import can

from drivers import wirearm_codec as codec
from drivers.wirearm_codec import DriveCommand, DriveControl
from firmware_host.apps.preflight.sdo import (
    PROBE_OBJECTS,
    NodeProbe,
    SdoAnswer,
    decode_upload_response,
    encode_upload_request,
)
from firmware_host.apps.preflight.traffic import Heard

DUPLICATE_WAIT_S = 0.01  # after an SDO answer, wait this long for a second node's answer


def _stamp(msg: can.Message, clock: Callable[[], float]) -> float:
    return msg.timestamp if msg.timestamp else clock()


def listen(bus: can.BusABC, duration_s: float,
           clock: Callable[[], float] = time.time) -> list[Heard]:
    """Every frame received for `duration_s` (of `clock`), with its receive time."""
    heard: list[Heard] = []
    end = clock() + duration_s
    while (left := end - clock()) > 0:
        msg = bus.recv(timeout=min(left, 0.05))
        if msg is not None:
            heard.append((_stamp(msg, clock), msg))
    return heard


def probe_cia402(bus: can.BusABC, node_ids: Iterable[int], timeout_s: float,
                 clock: Callable[[], float] = time.time,
                 ) -> tuple[dict[int, NodeProbe], list[Heard]]:
    """Read `PROBE_OBJECTS` from each node, one request at a time; every other frame that
    arrives meanwhile is returned with the answers (it is part of what was heard)."""
    probes: dict[int, NodeProbe] = {}
    heard: list[Heard] = []
    for node_id in node_ids:
        probe = probes[node_id] = NodeProbe(node_id)
        for index, subindex in PROBE_OBJECTS:
            probe.asked.append((index, subindex))
            try:
                bus.send(encode_upload_request(node_id, index, subindex), timeout=timeout_s)
            except can.CanError as err:
                probe.send_error = str(err)
                break
            answers = _answers(bus, node_id, index, subindex, timeout_s, clock, heard)
            probe.answers[(index, subindex)] = answers
            if not answers and index == 0x1000:
                break  # nobody there: do not wait out every other object too
    return probes, heard


def _answers(bus: can.BusABC, node_id: int, index: int, subindex: int, timeout_s: float,
             clock: Callable[[], float], heard: list[Heard]) -> list[SdoAnswer]:
    answers: list[SdoAnswer] = []
    # Waiting is real time whatever `clock` stamps with (a simulated clock may stand still).
    deadline = time.monotonic() + timeout_s
    response_id = 0x580 + node_id
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.05))
        if msg is None:
            if answers:
                break
            continue
        answer = decode_upload_response(msg) if msg.arbitration_id == response_id else None
        if answer is None or (answer.index, answer.subindex) != (index, subindex):
            heard.append((_stamp(msg, clock), msg))
            continue
        answers.append(answer)
        deadline = min(deadline, time.monotonic() + DUPLICATE_WAIT_S)
    return answers


PROBE_COMMANDS = 10  # DISABLE commands per wirearm drive, one every PROBE_COMMAND_PERIOD_S
PROBE_COMMAND_PERIOD_S = 0.02


def disable_command(command_id: int, counter: int) -> can.Message:
    """A DISABLE DriveCommand (setpoint 0, no feed-forward): a drive that answers commands
    answers it, and echoes its counter as `accepted_counter`."""
    return codec.encode_drive_command(command_id, DriveCommand(
        0.0, 0.0, DriveControl.DISABLE, counter % codec.COUNTER_MODULO))


def probe_wirearm(bus: can.BusABC, command_ids: dict[int, int],
                  clock: Callable[[], float] = time.time,
                  ) -> tuple[dict[int, list[tuple[float, int]]], list[Heard]]:
    """Send `PROBE_COMMANDS` DISABLE commands to each drive (index -> command id); return
    what was sent (index -> [(time, counter)]) and every frame heard meanwhile."""
    sent: dict[int, list[tuple[float, int]]] = {index: [] for index in command_ids}
    heard: list[Heard] = []
    for k in range(1, PROBE_COMMANDS + 1):
        for index, command_id in command_ids.items():
            now = clock()
            try:
                bus.send(disable_command(command_id, k), timeout=PROBE_COMMAND_PERIOD_S)
            except can.CanError:
                continue  # no ACK or a full queue: the missing replies say so
            sent[index].append((now, k % codec.COUNTER_MODULO))
        heard.extend(listen(bus, PROBE_COMMAND_PERIOD_S, clock))
    return sent, heard
