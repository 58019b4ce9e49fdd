"""Seeded bus-attack benchmark: a hostile node beside the lock-step loop (issue 17).

The demo scenario (shipped plant, demo jog script, the scripted pendant) runs while a third bus
end sends, every period after the plant: garbage (random IDs and bytes), mutations (bit flips of
frames it heard), replays (frames it recorded seconds ago), valid-CRC forgeries (a heard frame
decoded, its counter + 1, a value changed, re-encoded) and floods (bursts beyond the drain's
256 frames). Replays and forgeries start at `FORGE_FROM` of the run (a replayed or forged frame
with the live counter is a counter conflict, which faults its source for 1 s: before that the
arm gets to RUN through garbage, mutations and floods). Halfway, the pendant presses its e-stop and
holds it to the end: nothing the attacker sends may take the arm out of ESTOP.

From `OPERATOR_FROM` of the run (after the demo's jogs, before the press) the attacker also
forges operator frames: RESET / RUN / STOP commands, targets and e-stop releases of the pendant's
node, valid CRC and the heard counter + 1 (`operator_forgery`). With `--auth on` the pendant
signs its frames (drivers.operator_auth) and the controller its wirearm drive commands
(drivers.command_auth), a key file per node made for the run; the attacker, who has no key,
also sends garbage to and replays the Auth and DriveAuth frames it heard. `--drive cia402` or
`odrive` puts both drives on that protocol (garbage then also goes to its ids).

Reported: frames injected by kind, exceptions out of a cycle, unsafe commands (an ENABLE with a
setpoint more than 0.25 rad off the real pulley, a setpoint step beyond the rate limit), a real
tension above the fault limit while not stopped, state changes by (from, to, fault), the state
changes other than the start-up's and the pendant's own press (`state_changes_by_attacker`),
targets the controller took in that window (`targets_taken_from_attacker`) and any restart while
the pendant holds its e-stop (must be 0). `attacker_changes_by_kind` splits the attacker's
changes into stops (into FAULT or ESTOP, RUN -> READY) and starts (every other);
`running_s_under_operator_forgery` is how long the arm was in READY or RUN while forged
operator frames came (what they had to act on), and `drive_setpoint_off_position` counts cycles
in which a simulated motor was ENABLED with its setpoint more than 0.25 rad off its position
(told so by anyone: the controller or a forger on the drive's command ids). `--auth both` runs
both and reports {"off", "on"}; `--seeds N` one object per seed.

    python -m benchmarks.bench_bus_attack [--seconds 36] [--seed 1] [--seeds 1]
        [--auth off|on|both] [--drive wirearm|cia402|odrive]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import random
import tempfile
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from drivers import wirearm_codec as codec
from drivers.config import AuthConfig, BusConfig, FrameIds
from drivers.layout import ALL_LAYOUTS
from drivers.operator_auth import FrameSigner
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from drivers.wirearm_codec import (
    DriveControl,
    DriveState,
)
from firmware_host.apps.demo import (
    DEMO_SCRIPT,
)
from firmware_host.apps.lockstep_loop import (
    LockstepLoop,
)
from firmware_host.commands.demo import with_drive_protocol
from firmware_host.core.state_machine import (
    State,
)
from tests.loop_support import ARM, BUS, CONTROL, SIM

IDS = FrameIds(BUS)
FORGERY_RATE = 0.01  # per heard frame of a forgeable ID, from FORGE_FROM of the run on
FORGE_FROM = 0.75
OPERATOR_FROM = 0.45  # operator forgeries from here (the demo's jogs are over by then)
OPERATOR_FORGERY_RATE = 0.05  # per period
UNSAFE_OFFSET_RAD = 0.25  # an enabled setpoint this far off the real pulley is unsafe
_FORGEABLE: dict[int, tuple[Callable[[can.Message], Any], Callable[[int, Any], can.Message],
                            str, float]] = {
    IDS.tension[0]: (codec.decode_tension, codec.encode_tension, "tension_n", 3.0),
    IDS.tension[1]: (codec.decode_tension, codec.encode_tension, "tension_n", 3.0),
    IDS.drive_status[0]: (codec.decode_drive_status, codec.encode_drive_status, "position_rad",
                          0.5),
    IDS.drive_status[1]: (codec.decode_drive_status, codec.encode_drive_status, "position_rad",
                          0.5),
    IDS.jog: (codec.decode_jog, codec.encode_jog, "tip_angle_rate_rad_s", 0.3),
}
_ALL_IDS = sorted({*IDS.named_ids().values(), 0x7FF})
del ALL_LAYOUTS  # the layouts define the IDs above; imported for the reader


class Attacker:
    """What one period of attack sends, from what the attacker heard (seeded)."""

    def __init__(self, rng: random.Random, forge_from_s: float,
                 operator_from_s: float = float("inf"), garbage_ids: list[int] | None = None,
                 ids: FrameIds = IDS, pendant_node: int = BUS.pendant_node_id) -> None:
        self.rng = rng
        self.forge_from_s = forge_from_s
        self.operator_from_s = operator_from_s
        self.garbage_ids = garbage_ids or _ALL_IDS
        self.ids = ids
        self.pendant_node = pendant_node
        self._operator_counters = {ids.command: 0, ids.target: 0, ids.estop: 0}
        self.recorded: list[can.Message] = []
        self.sent: Counter[str] = Counter()

    def frames(self, now: float, heard: list[can.Message]) -> list[can.Message]:
        rng, out = self.rng, []
        self.recorded.extend(heard)
        del self.recorded[:-5000]
        for _ in range(rng.randint(0, 6)):
            out.append(self._garbage())
        for msg in rng.sample(heard, min(len(heard), 2)):
            out.append(self._mutate(msg))
        if now >= self.forge_from_s and len(self.recorded) > 1000:
            for _ in range(rng.randint(0, 3)):
                self._count("replay")
                out.append(self.recorded[rng.randrange(len(self.recorded) - 1000)])
        for msg in heard:
            if (now >= self.forge_from_s and msg.arbitration_id in _FORGEABLE
                    and rng.random() < FORGERY_RATE):
                forged = self._forge(msg)
                if forged is not None:
                    out.append(forged)
        if rng.random() < 0.002:  # a flood: one burst beyond the drain's bound
            out += [self._garbage("flood") for _ in range(300)]
        if now >= self.operator_from_s:
            out += self._forge_operator(heard)
        return out

    def _forge_operator(self, heard: list[can.Message]) -> list[can.Message]:
        """A forged command, target or e-stop release now and then, its counter the heard + 1."""
        ids, counters = self.ids, self._operator_counters
        for msg in heard:
            with contextlib.suppress(Exception):
                if msg.arbitration_id == ids.command:
                    counters[ids.command] = codec.decode_controller_command(msg).counter
                elif msg.arbitration_id == ids.target:
                    counters[ids.target] = codec.decode_target(msg).counter
                elif msg.arbitration_id == ids.estop:
                    estop = codec.decode_estop(msg)
                    if estop.source_node == self.pendant_node:
                        counters[ids.estop] = estop.counter
        if self.rng.random() >= OPERATOR_FORGERY_RATE:
            return []
        frame_id = self.rng.choice(sorted(counters))
        counter = counters[frame_id] = (counters[frame_id] + 1) % codec.COUNTER_MODULO
        self._count("operator_forgery")
        if frame_id == ids.command:
            kind = self.rng.choice((codec.ControllerCommandKind.RESET,
                                    codec.ControllerCommandKind.RUN,
                                    codec.ControllerCommandKind.STOP))
            return [codec.encode_controller_command(frame_id,
                                                    codec.ControllerCommand(kind, counter))]
        if frame_id == ids.target:
            return [codec.encode_target(frame_id,
                                        codec.Target(self.rng.uniform(-0.5, 0.5), counter))]
        return [codec.encode_estop(frame_id, codec.EStop(False, self.pendant_node, counter))]

    def _count(self, kind: str) -> None:
        self.sent[kind] += 1

    def _garbage(self, kind: str = "garbage") -> can.Message:
        self._count(kind)
        rng = self.rng
        return can.Message(arbitration_id=rng.choice(self.garbage_ids), is_extended_id=False,
                           data=bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))))

    def _mutate(self, msg: can.Message) -> can.Message:
        self._count("mutation")
        data = bytearray(msg.data)
        if data:
            data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data)

    def _forge(self, msg: can.Message) -> can.Message | None:
        decode, encode, field, spread = _FORGEABLE[msg.arbitration_id]
        try:
            value: Any = decode(msg)
        except Exception:
            return None
        changed = dataclasses.replace(
            value, counter=(value.counter + 1) % codec.COUNTER_MODULO,
            **{field: getattr(value, field) + self.rng.uniform(-spread, spread)})
        try:
            frame: can.Message = encode(msg.arbitration_id, changed)
        except ValueError:
            return None
        self._count("forgery")
        return frame


def run(seconds: float, seed: int, auth: bool = False,
        drive: str = "wirearm") -> dict[str, Any]:
    """One seeded run; with `auth` the pendant signs and so does the controller its wirearm
    drive commands (a key file per node made for the run). `drive`: both drives' protocol."""
    with tempfile.TemporaryDirectory() as directory:
        bus = BUS if drive == "wirearm" else with_drive_protocol(BUS, drive)
        signer = None
        if auth:
            key_rng = random.Random(seed + 1)
            paths = []
            for name in ("pendant", "drive1", "drive2"):
                key = bytes(key_rng.randrange(256) for _ in range(32))
                paths.append(Path(directory) / f"{name}.key")
                paths[-1].write_text(key.hex(), encoding="ascii")
                paths[-1].chmod(0o600)
                if name == "pendant":
                    signer = FrameSigner(key, bus.auth.auth_id)
            bus = dataclasses.replace(bus, auth=AuthConfig(
                enabled=True, key_file=str(paths[0]),
                drive_key_files=(str(paths[1]), str(paths[2]))))
        result = _run(seconds, seed, bus, OperatorFrames(FrameIds(bus), signer=signer))
        result["drive"] = drive
        return result


def _run(seconds: float, seed: int, bus: BusConfig, operator: OperatorFrames) -> dict[str, Any]:
    hold_from = seconds / 2
    script = f"{DEMO_SCRIPT}\nwait {max(hold_from - 12.0, 0.1)}\nestop\n"
    frames = list(scheduled_frames(parse_jog_script(script, bus.limits), operator,
                                   until_s=seconds))
    press_s = next(t for t, m in frames
                   if m.arbitration_id == IDS.estop and codec.decode_estop(m).stop)
    garbage_ids = attacked_ids(bus)
    operator_from_s = OPERATOR_FROM * seconds
    attacker = Attacker(random.Random(seed), FORGE_FROM * seconds, operator_from_s,
                        garbage_ids)
    result: dict[str, Any] = {"seconds": seconds, "seed": seed, "auth": bus.auth.enabled,
                              "exceptions": 0, "unsafe_enable": 0, "unsafe_rate": 0,
                              "over_tension_unnoticed": 0, "restart_under_held_estop": 0,
                              "targets_taken_from_attacker": 0,
                              "drive_setpoint_off_position": 0}
    changes: Counter[str] = Counter()
    by_attacker: Counter[str] = Counter()
    by_kind: Counter[str] = Counter()
    running_s = 0.0  # in READY or RUN while forged operator frames come, before the press
    last_enabled: dict[int, float] = {}
    rate_step = CONTROL.pulley_velocity_limit_rad_s * CONTROL.period_s + 1e-6
    with LockstepLoop(ARM, CONTROL, bus, SIM, operator_frames=frames) as loop:
        targets = loop.executive.targets
        last_goal: float | None = None
        listener = loop.open_listener()
        attack_end = loop.open_listener(receive_ids=())
        sent: set[tuple[int, bytes]] = set()
        previous = None
        for _ in range(round(seconds / loop.period_s)):
            loop.cycle_index += 1
            now = loop.cycle_index * loop.period_s
            truth = loop.advance_world(now)
            for drive in loop.plant.drives:  # what the motors were told, by anyone
                if (drive.state is DriveState.ENABLED
                        and abs(drive.setpoint_rad - drive.position_rad) > UNSAFE_OFFSET_RAD):
                    result["drive_setpoint_off_position"] += 1
            heard = []
            while (msg := listener.recv(timeout=0.0)) is not None:
                key = (msg.arbitration_id, bytes(msg.data))
                if key in sent:
                    sent.discard(key)
                    continue
                heard.append(msg)
                _judge_command(msg, truth, last_enabled, rate_step, result)
            for frame in attacker.frames(now, heard):
                sent.add((frame.arbitration_id, bytes(frame.data)))
                with contextlib.suppress(can.CanError):
                    attack_end.send(frame)
            try:
                report = loop.executive.cycle(now, loop.period_s)
            except Exception:
                result["exceptions"] += 1
                continue
            state = report.state
            if previous is not None and state is not previous:
                change = f"{previous.name}->{state.name}:{report.fault.name}"
                changes[change] += 1
                if not _pendant_made(previous, state, now, press_s, changes):
                    by_attacker[change] += 1
                    by_kind["stop" if _is_stop(previous, state) else "start"] += 1
                if now > press_s and previous is State.ESTOP:
                    result["restart_under_held_estop"] += 1
            previous = state
            if operator_from_s <= now < press_s and state in (State.READY, State.RUN):
                running_s += loop.period_s
            # The pendant's script sends no target after the demo's jogs: a new goal from
            # operator_from_s on came from the attacker.
            if targets.goal_rad is not None and targets.goal_rad != last_goal \
                    and now >= operator_from_s:
                result["targets_taken_from_attacker"] += 1
            last_goal = targets.goal_rad
            if (max(float(x) for x in truth.cell_tension_n) > CONTROL.over_tension_fault_n
                    and state not in (State.FAULT, State.ESTOP)):
                result["over_tension_unnoticed"] += 1
        listener.shutdown()
        attack_end.shutdown()
        result["frames_received_by_controller"] = loop.executive.reader.frames_received
        result["fault_reason_at_end"] = loop.executive.machine.fault_reason.name
        result["estop_pressed_by_at_end"] = loop.executive.operator.estop_pressed_by
        result["plant_drive_faults_at_end"] = [drive.faults.name or str(int(drive.faults))
                                               for drive in loop.plant.drives]
    result["injected"] = dict(attacker.sent)
    result["injected_total"] = sum(attacker.sent.values())
    result["state_changes"] = dict(changes)
    result["state_changes_by_attacker"] = dict(by_attacker)
    result["attacker_changes_by_kind"] = {"stop": by_kind["stop"], "start": by_kind["start"]}
    result["running_s_under_operator_forgery"] = round(running_s, 3)
    result["operator_forgery_window_s"] = round(press_s - operator_from_s, 3)
    return result


def attacked_ids(bus: BusConfig) -> list[int]:
    """The ids garbage goes to: every frame of ours, the drives' own protocol's, the tags'."""
    ids = FrameIds(bus)
    return sorted({*_ALL_IDS, *ids.named_ids().values(), *ids.protocol_to_drives,
                   *ids.protocol_to_controller, *ids.auth, *ids.drive_auth_named().values()})


def _is_stop(previous: State, state: State) -> bool:
    """A change towards stopped: into FAULT or ESTOP, or RUN -> READY (a STOP)."""
    return state in (State.FAULT, State.ESTOP) or (previous, state) == (State.RUN, State.READY)


def _pendant_made(previous: State, state: State, now: float, press_s: float,
                  changes: Counter[str]) -> bool:
    """The changes the pendant's script makes: the start-up (devices, pretension, auto-run,
    once each) and its own press. Every other change is the attacker's doing."""
    if state is State.ESTOP and 0.0 <= now - press_s <= 0.1:
        return True
    start_up = {(State.WAIT_DEVICES, State.PRETENSION), (State.PRETENSION, State.RUN),
                (State.PRETENSION, State.READY)}
    key = f"{previous.name}->{state.name}:NONE"
    return (previous, state) in start_up and changes[key] == 1


def _judge_command(msg: can.Message, truth: Any, last_enabled: dict[int, float],
                   rate_step: float, result: dict[str, Any]) -> None:
    if msg.arbitration_id not in IDS.drive_command:
        return
    index = IDS.drive_command.index(msg.arbitration_id)
    try:
        command = codec.decode_drive_command(msg)
    except Exception:
        return
    if command.control is not DriveControl.ENABLE:
        last_enabled.pop(index, None)
        return
    if abs(command.position_rad - float(truth.pulley_rad[index])) > UNSAFE_OFFSET_RAD:
        result["unsafe_enable"] += 1
    last = last_enabled.get(index)
    if last is not None and abs(command.position_rad - last) > rate_step:
        result["unsafe_rate"] += 1
    last_enabled[index] = command.position_rad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=36.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--seeds", type=int, default=1,
                        help="run seeds seed .. seed + N - 1 (a JSON object per seed)")
    parser.add_argument("--auth", choices=("off", "on", "both"), default="off",
                        help="authenticated operator frames and wirearm drive commands "
                             "(drivers.operator_auth, drivers.command_auth)")
    parser.add_argument("--drive", choices=("wirearm", "cia402", "odrive"), default="wirearm",
                        help="both drives' protocol")
    args = parser.parse_args()
    modes = ("off", "on") if args.auth == "both" else (args.auth,)
    results = {seed: {mode: run(args.seconds, seed, auth=mode == "on", drive=args.drive)
                      for mode in modes}
               for seed in range(args.seed, args.seed + args.seeds)}
    # One seed, one mode: the run's object; one seed, both: {"off", "on"}; several: by seed.
    per_seed = {seed: by_mode if len(modes) > 1 else by_mode[modes[0]]
                for seed, by_mode in results.items()}
    result = per_seed[args.seed] if args.seeds == 1 else {str(k): v for k, v in per_seed.items()}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
