"""The plant core: `Plant.handle(msg, now_s)`, `Plant.step(now_s)`, `Plant.outgoing(now_s)`.

One object is the two drives, the two load cells and the arm. It never reads a clock (but once,
with `auth.enabled`: the wall clock in ms as its drives' first acceptable DriveAuth freshness,
which no simulated quantity depends on) and never touches a bus: the real-time runner
(`sim.realtime`) and the lock-step harness (`sim.lockstep`) drive the same code, so a lock-step
run is deterministic for a given seed. Per call of `step`: faults that start now take effect,
the drives integrate in sub-steps of at most `step_period_s`, the routing friction follows the
pulley motion, the shape is re-solved warm-started from the previous ones (quasi-static;
`CoupledArm.solve`), and the load cells sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import can
import numpy as np

from controller.statics import NO_LOAD, TipLoad
from drivers.command_auth import CommandVerifier
from drivers.config import BusConfig, FrameIds
from drivers.errors import FrameError
from drivers.operator_auth import freshness_floor, load_key
from drivers.wirearm_codec import DriveFault, TensionFlag, decode_estop
from sim.config import SimConfig
from sim.devices import SimDrive, SimLoadCell
from sim.equilibrium import CoupledArm, Equilibrium, wire_stiffness_n_per_m
from sim.faults import FaultKind, FaultSpec
from sim.friction import RoutingFriction
from sim.protocols import make_protocol_devices
from sim.truth import Truth, truth_frames


class _Periodic:
    """Frames due at start + k * period, k = 0, 1, ...; a late caller gets one, not a burst."""

    def __init__(self, rate_hz: float, start_s: float) -> None:
        self.period_s = math.inf if rate_hz <= 0.0 else 1.0 / rate_hz
        self.start_s = start_s
        self.index = 0

    def due(self, now_s: float) -> bool:
        if math.isinf(self.period_s):  # rate 0: never (0 * inf would be NaN, i.e. "due")
            return False
        if self.start_s + self.index * self.period_s > now_s + 1e-9:
            return False
        behind = math.floor((now_s + 1e-9 - self.start_s) / self.period_s)
        self.index = max(self.index, behind) + 1
        return True


def drive_verifiers(bus_config: BusConfig) -> list[CommandVerifier | None]:
    """Each wirearm drive's check of its signed commands while `auth.enabled` (the drive's
    key file from `auth.drive_key_files`, checked like the controller's), else None."""
    auth, drive_auth = bus_config.auth, FrameIds(bus_config).drive_auth
    if not auth.enabled:
        return [None] * len(drive_auth)
    floor = freshness_floor(auth.freshness_window_s)
    return [None if frame_id is None else CommandVerifier(
        load_key(auth.drive_key_files[index], f"auth.drive_key_files[{index}]"),
        freshness_floor=floor) for index, frame_id in enumerate(drive_auth)]


class Plant:
    """The simulated arm on the bus (drives, load cells, wires, arm), stepped by its caller.

    config: the plant's truth and devices; bus_config: frame IDs (the controller's bus.yaml);
    faults: what to inject (default: `config.scenario.faults`); start_s: the clock's value at
    power-up (drives report STARTING for `startup_s` after it).
    """

    def __init__(self, config: SimConfig, bus_config: BusConfig | None = None, *,
                 faults: Sequence[FaultSpec] | None = None, start_s: float = 0.0) -> None:
        self.config = config
        bus_config = bus_config or BusConfig()
        self.ids = FrameIds(bus_config)
        self.faults = tuple(config.scenario.fault_specs() if faults is None else faults)
        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self.drives = [SimDrive(config.drives, status_id, verifier=verifier)
                       for status_id, verifier in zip(self.ids.drive_status,
                                                      drive_verifiers(bus_config), strict=True)]
        # The firmware in front of each motor for cia402/odrive drives (None: our protocol).
        self.protocol_devices = make_protocol_devices(bus_config, self.drives, start_s)
        self.cells = [SimLoadCell(config.load_cells, i, frame_id, np.random.default_rng(seeds[i]))
                      for i, frame_id in enumerate(self.ids.tension)]
        self._bus_rng = np.random.default_rng(seeds[2])
        stiffness = wire_stiffness_n_per_m(config.arm, config.wires.series_compliance_m_per_n)
        self.wire_stiffness_n_per_m = np.full(2, stiffness)
        initial_tension = np.asarray(config.wires.initial_tension_n)
        slack = np.where(initial_tension > 0.0, -initial_tension / stiffness,
                         np.asarray(config.wires.initial_slack_m))
        self.arm = CoupledArm(config.arm, self.wire_stiffness_n_per_m.copy(), slack)
        self.friction = RoutingFriction(config.friction)
        self.time_s = start_s
        self.steps = 0
        self.unconverged_steps = 0
        self.estop = False
        self._started: set[int] = set()
        self._delayed: list[tuple[float, can.Message]] = []
        self._status = _Periodic(config.drives.status_rate_hz, start_s)
        self._tension = _Periodic(config.load_cells.frame_rate_hz, start_s)
        self._truth = _Periodic(config.truth_rate_hz, start_s)
        self._reel_in = (0.0, 0.0)
        self._pulley_radius_m = config.arm.pulley_radius_m
        # The scripted loads as values made once (a TipLoad checks its fields when made).
        self._tip_loads = [(step.at_s, TipLoad(step.fex_n, step.fey_n, step.me_nm))
                           for step in config.scenario.tip_loads]
        self._equilibrium = self._solve(np.zeros(config.arm.link_count), start_s)
        self._sample_cells(start_s)
        self._snapshot = self._make_truth(start_s)

    # -- receive -------------------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float) -> bool:
        """One frame from the bus at now_s; True if a device used it."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return False
        frame_id = msg.arbitration_id
        # Broadcasts (NMT, SYNC) reach every emulated drive that listens to them.
        used = [device.handle(msg, now_s) for device in self.protocol_devices
                if device is not None and frame_id in device.receive_ids()]
        if used:
            return any(used)
        if frame_id in self.ids.drive_auth:
            return self.drives[self.ids.drive_auth.index(frame_id)].handle_auth(msg, now_s)
        if frame_id in self.ids.drive_command:
            index = self.ids.drive_command.index(frame_id)
            if self.protocol_devices[index] is not None:
                return False  # that motor speaks another protocol
            return self.drives[index].handle(msg, now_s)
        if frame_id == self.ids.estop:
            return self._handle_estop(msg)
        return False  # heartbeats and anything else: nothing to do

    def _handle_estop(self, msg: can.Message) -> bool:
        try:
            estop = decode_estop(msg)
        except FrameError:
            return False
        self.estop = estop.stop
        for drive in self.drives:
            drive.handle_estop(estop.stop)
        return True

    # -- physics -------------------------------------------------------------------------------
    def step(self, now_s: float) -> Truth:
        """Advance everything to now_s (quasi-static arm) and return the truth there."""
        dt_s = now_s - self.time_s
        if dt_s <= 0.0:
            return self._snapshot
        if self.faults:
            self._apply_faults(now_s)
        substeps = max(1, math.ceil(dt_s / self.config.step_period_s - 1e-9))
        if substeps == 1:
            for drive in self.drives:
                drive.advance(dt_s, now_s)
        else:
            for k in range(1, substeps + 1):
                t = self.time_s + dt_s * k / substeps
                for drive in self.drives:
                    drive.advance(dt_s / substeps, t)
        for device in self.protocol_devices:
            if device is not None:
                device.advance(now_s)
        self.time_s = now_s
        self.steps += 1
        self._equilibrium = self._solve(self._equilibrium.theta_rad, now_s)
        self._sample_cells(now_s)
        self._snapshot = self._make_truth(now_s)
        return self._snapshot

    def _solve(self, theta_start: np.ndarray, now_s: float) -> Equilibrium:
        radius = self._pulley_radius_m
        drive1, drive2 = self.drives
        reel1, reel2 = drive1.position_rad * radius, drive2.position_rad * radius
        ratio = self.friction.update_pair(reel1 - self._reel_in[0], reel2 - self._reel_in[1])
        self._reel_in = (reel1, reel2)
        equilibrium = self.arm.solve(self._reel_in, ratio, self.tip_load(now_s), theta_start)
        if not equilibrium.converged:
            self.unconverged_steps += 1
        for drive, tension in zip(self.drives, equilibrium.spring_tension_n.tolist(),
                                  strict=True):
            drive.load_torque_nm = tension * radius
        return equilibrium

    def _sample_cells(self, now_s: float) -> None:
        for cell, tension in zip(self.cells, self._equilibrium.spring_tension_n.tolist(),
                                 strict=True):
            cell.sample(tension, now_s)

    def tip_load(self, now_s: float) -> TipLoad:
        """The scripted tip load in force at now_s (the last step that has begun)."""
        load = NO_LOAD
        for at_s, step_load in self._tip_loads:
            if at_s <= now_s:
                load = step_load
        return load

    def _apply_faults(self, now_s: float) -> None:
        for index, fault in enumerate(self.faults):
            active = fault.active(now_s)
            starting = active and index not in self._started
            if starting:
                self._started.add(index)
            for device in (0, 1):
                if fault.hits(device):
                    self._apply_device_fault(fault.kind, device, active, starting)

    def _apply_device_fault(self, kind: FaultKind, device: int, active: bool,
                            starting: bool) -> None:
        if kind is FaultKind.WIRE_BREAK and starting:
            self.arm.stiffness_n_per_m[device] = 0.0  # for good: a broken wire stays broken
        elif kind is FaultKind.MOTOR_FAULT and starting:
            self.drives[device].raise_fault(DriveFault.OVERCURRENT)
        elif kind is FaultKind.STUCK_MOTOR:
            self.drives[device].stuck = active
        elif kind is FaultKind.SENSOR_SATURATION:
            self._force_flag(device, TensionFlag.SATURATED, active)
        elif kind is FaultKind.SENSOR_FAULT:
            self._force_flag(device, TensionFlag.SENSOR_FAULT, active)

    def _force_flag(self, device: int, flag: TensionFlag, active: bool) -> None:
        cell = self.cells[device]
        cell.forced_flags = cell.forced_flags | flag if active else cell.forced_flags & ~flag

    # -- transmit ------------------------------------------------------------------------------
    def outgoing(self, now_s: float) -> list[can.Message]:
        """The frames due by now_s (status, tension, truth), with bus faults applied."""
        device_frames: list[can.Message] = []
        if self._status.due(now_s):
            for drive, device in zip(self.drives, self.protocol_devices, strict=True):
                if device is None:
                    device_frames.append(drive.status_frame(now_s))
                else:
                    device_frames.extend(device.status_frames(now_s))
        for device in self.protocol_devices:
            if device is not None:
                device_frames.extend(device.outgoing(now_s))
        if self._tension.due(now_s):
            for index, cell in enumerate(self.cells):
                if not self.faults:
                    device_frames.append(cell.frame())
                elif not self._fault_active(FaultKind.LOADCELL_SILENT, now_s, index):
                    device_frames.append(self._maybe_corrupt(cell.frame(), index, now_s))
        frames = (self._bus_faults(device_frames, now_s) if self.faults or self._delayed
                  else device_frames)
        if self._truth.due(now_s):
            frames.extend(truth_frames(self.config_truth_base, self._snapshot))
        return frames

    @property
    def config_truth_base(self) -> int:
        return self.ids.truth_tip_angle

    def _fault_active(self, kind: FaultKind, now_s: float, device: int | None = None) -> bool:
        return any(f.kind is kind and f.active(now_s) and (device is None or f.hits(device))
                   for f in self.faults)

    def _maybe_corrupt(self, frame: can.Message, index: int, now_s: float) -> can.Message:
        if self._fault_active(FaultKind.BAD_CRC, now_s, index):
            frame.data[-1] ^= 0xA5  # any change of the CRC byte: the check must fail
        return frame

    def _bus_faults(self, frames: list[can.Message], now_s: float) -> list[can.Message]:
        if self._fault_active(FaultKind.SILENT_BUS, now_s):
            frames = []
        for fault in self.faults:
            if fault.kind is FaultKind.DROP_FRAMES and fault.active(now_s):
                frames = [f for f in frames if self._bus_rng.random() >= fault.fraction]
        for fault in self.faults:
            if fault.kind is FaultKind.DELAY_FRAMES and fault.active(now_s):
                self._delayed.extend((now_s + fault.delay_s, f) for f in frames)
                frames = []
        released = [f for release_s, f in self._delayed if release_s <= now_s + 1e-9]
        self._delayed = [(r, f) for r, f in self._delayed if r > now_s + 1e-9]
        return released + frames

    # -- truth ---------------------------------------------------------------------------------
    def truth(self) -> Truth:
        """The latest truth snapshot (after the last `step`)."""
        return self._snapshot

    def _make_truth(self, now_s: float) -> Truth:
        # The equilibrium's and the friction's arrays are read-only and never reused for
        # another state, so the snapshot shares them instead of copying.
        eq = self._equilibrium
        drive1, drive2 = self.drives
        return Truth(
            time_s=now_s, step=self.steps, theta_rad=eq.theta_rad, tip=eq.tip,
            arm_tension_n=eq.arm_tension_n, cell_tension_n=eq.spring_tension_n,
            reel_in_m=np.array(self._reel_in),
            pulley_rad=np.array((drive1.position_rad, drive2.position_rad)),
            friction_ratio=self.friction.ratio, load=self.tip_load(now_s),
            solver_iterations=eq.iterations, converged=eq.converged)
