"""The simulated plant's configuration (`configs/sim.yaml`): the arm's "truth" and its devices.

Loaded with the project's one loader (`controller.config.schema.load_yaml`). The truth arm
defaults differ from `configs/arm.yaml` the way a real arm differs from its model: exact chord
wire geometry, joint stiffness +3 %, wire spacing -3 %, vertebrae 4 % heavier, friction on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from controller.config import ArmConfig, load_yaml, spec
from sim.faults import FaultSpec, parse_fault

TRUTH_ARM = ArmConfig(wire_model="chord", joint_stiffness_nm_per_rad=0.1046,
                      wire_spacing_m=0.01044, vertebra_mass_kg=0.00294)


@dataclass(frozen=True)
class WireSimConfig:
    series_compliance_m_per_n: float = spec(
        default=2.0e-5, unit="m/N", min=0.0, max=1.0,
        doc="load cell + routing compliance in series with the free wire l/(E A)")
    initial_slack_m: tuple[float, float] = spec(
        default=(0.0015, 0.0012), unit="m", min=0.0, max=0.1,
        doc="wire slack at start (pulley at 0, arm straight); the pretension phase takes it up")
    initial_tension_n: tuple[float, float] = spec(
        default=(0.0, 0.0), unit="N", min=0.0, max=1000.0,
        doc="if > 0: the wire starts taut at this tension (straight arm) instead of slack")


@dataclass(frozen=True)
class FrictionSimConfig:
    enabled: bool = spec(default=True, doc="capstan friction along the wire routing")
    coefficient: float = spec(default=0.05, min=0.0, max=2.0, doc="Coulomb coefficient mu")
    wrap_angle_rad: tuple[float, float] = spec(
        default=(math.pi / 2, math.pi / 2), unit="rad", min=0.0, max=20.0,
        doc="total wrap angle of each wire's routing (capstan ratio exp(mu * wrap))")
    presliding_m: float = spec(
        default=5.0e-5, unit="m", min=0.0, min_exclusive=True, max=0.01,
        doc="wire travel over which friction turns round after a reversal (stiction, Dahl)")


@dataclass(frozen=True)
class DriveSimConfig:
    bandwidth_hz: float = spec(default=40.0, unit="Hz", min=0.1, max=5000.0,
                               doc="position loop natural frequency (2nd order)")
    damping_ratio: float = spec(default=1.0, min=0.05, max=10.0, doc="position loop damping")
    velocity_limit_rad_s: float = spec(default=20.0, unit="rad/s", min=0.0,
                                       min_exclusive=True, max=1000.0)
    acceleration_limit_rad_s2: float = spec(default=2000.0, unit="rad/s^2", min=0.0,
                                            min_exclusive=True, max=1e6)
    encoder_counts_per_rev: int = spec(default=16384, min=4, max=1 << 24,
                                       doc="reported position is quantised to one count")
    watchdog_timeout_s: float = spec(default=0.05, unit="s", min=0.0, min_exclusive=True,
                                     max=10.0, doc="no valid command this long -> hold + fault")
    following_error_limit_rad: float = spec(default=1.0, unit="rad", min=0.0,
                                            min_exclusive=True, max=1000.0,
                                            doc="|setpoint - position| beyond this -> fault")
    startup_s: float = spec(default=0.05, unit="s", min=0.0, max=10.0,
                            doc="drive reports STARTING this long after power-up")
    status_rate_hz: float = spec(default=1000.0, unit="Hz", min=1.0, max=10000.0)
    max_counter_step: int = spec(default=2, min=1, max=14,
                                 doc="largest accepted command counter advance")
    rejected_flag_hold_s: float = spec(default=0.1, unit="s", min=0.0, max=10.0,
                                       doc="COMMAND_REJECTED stays set this long after a reject")
    friction_torque_nm: float = spec(
        default=0.004, unit="N*m", min=0.0, max=10.0,
        doc="the drive's own Coulomb friction at the pulley (bearings, gearbox): in the torque "
            "and current it reports, not in the wire")


@dataclass(frozen=True)
class LoadCellSimConfig:
    noise_std_n: float = spec(default=0.01, unit="N", min=0.0, max=100.0,
                              doc="white noise per sample, standard deviation")
    offset_n: tuple[float, float] = spec(default=(0.03, -0.02), unit="N", min=-100.0,
                                         max=100.0, doc="zero offset of each cell")
    resolution_n: float = spec(default=0.001, unit="N", min=0.0, max=10.0,
                               doc="ADC step (0 = only the frame's 10 uN)")
    sample_rate_hz: float = spec(default=1000.0, unit="Hz", min=1.0, max=100000.0)
    frame_rate_hz: float = spec(default=1000.0, unit="Hz", min=1.0, max=10000.0)
    full_scale_n: float = spec(default=50.0, unit="N", min=0.0, min_exclusive=True,
                               max=10000.0, doc="reading clips here and flags SATURATED")


@dataclass(frozen=True)
class TipLoadStep:
    at_s: float = spec(default=0.0, unit="s", min=0.0, max=1e6,
                       doc="from this time on the tip load is this one")
    fex_n: float = spec(default=0.0, unit="N", min=-1000.0, max=1000.0)
    fey_n: float = spec(default=0.0, unit="N", min=-1000.0, max=1000.0,
                        doc="a hung weight is negative")
    me_nm: float = spec(default=0.0, unit="N*m", min=-100.0, max=100.0)


@dataclass(frozen=True)
class ScenarioConfig:
    tip_loads: tuple[TipLoadStep, ...] = spec(default=(), doc="tip load steps, by time")
    faults: tuple[str, ...] = spec(default=(), doc="fault specs, e.g. 'wire-break@3'")

    def validate(self) -> list[tuple[str, object, str]]:
        problems: list[tuple[str, object, str]] = []
        for index, text in enumerate(self.faults):
            try:
                parse_fault(text)
            except ValueError as err:
                problems.append((f"faults[{index}]", text, str(err)))
        return problems

    def fault_specs(self) -> tuple[FaultSpec, ...]:
        return tuple(parse_fault(text) for text in self.faults)


_WIRES = WireSimConfig()
_FRICTION = FrictionSimConfig()
_DRIVES = DriveSimConfig()
_CELLS = LoadCellSimConfig()
_SCENARIO = ScenarioConfig()


@dataclass(frozen=True)
class SimConfig:
    seed: int = spec(default=1, min=0, max=2**31 - 1, doc="seed of every random number")
    step_period_s: float = spec(default=0.001, unit="s", min=1e-5, max=0.1,
                                doc="plant update period (real-time runner, lock-step step)")
    truth_rate_hz: float = spec(default=100.0, unit="Hz", min=0.0, max=10000.0,
                                doc="truth frames on the debug IDs (0 = none)")
    arm: ArmConfig = spec(default=TRUTH_ARM)  # noqa: RUF009 - frozen, immutable
    wires: WireSimConfig = spec(default=_WIRES)  # noqa: RUF009 - frozen, immutable
    friction: FrictionSimConfig = spec(default=_FRICTION)  # noqa: RUF009 - frozen, immutable
    drives: DriveSimConfig = spec(default=_DRIVES)  # noqa: RUF009 - frozen, immutable
    load_cells: LoadCellSimConfig = spec(default=_CELLS)  # noqa: RUF009 - frozen, immutable
    scenario: ScenarioConfig = spec(default=_SCENARIO)  # noqa: RUF009 - frozen, immutable

    def validate(self) -> list[tuple[str, object, str]]:
        problems: list[tuple[str, object, str]] = []
        if self.arm.wire_model != "chord":
            # The plant's wire energy is T_j * dP_j with the exact chord path; the `ideal`
            # torque model is not the gradient of that energy.
            problems.append(("arm.wire_model", self.arm.wire_model,
                             "the plant's truth must use 'chord'"))
        for index, (slack, tension) in enumerate(
                zip(self.wires.initial_slack_m, self.wires.initial_tension_n, strict=True)):
            if slack > 0.0 and tension > 0.0:
                problems.append((f"wires.initial_tension_n[{index}]", tension,
                                 "must be 0 when initial_slack_m is > 0 (slack or taut)"))
        return problems


def load_sim_config(path: str | Path) -> SimConfig:
    """Read and check `configs/sim.yaml` (raises `ConfigError` naming file, key and value)."""
    return load_yaml(SimConfig, path)
