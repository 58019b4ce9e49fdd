"""Identification experiments as pulley programs the control law runs in `Mode.EXPERIMENT`.

Pure, like the rest of `controller/`: `ExperimentProgram.offsets_rad(inputs, dt)` turns one
cycle's measurements into the pulleys' offsets from their zero, (common w, differential u):
pulley 1 goes to zero + w + u, pulley 2 to zero + w - u. The control law adds the zero and
applies its travel and rate limits; the executive's watchdogs stay in charge.

The experiments (docs/calibration.md has the physics):
- `equal`: both wires ramped together, mean tension from the pretension up to
  `equal_high_n`, down to `equal_low_n`, and up to `differential_common_n`. The differential
  offset stays 0, so the arm keeps its shape and reel-in against tension is the series
  compliance. The common loop is an integrator on the mean tension whose gain assumes the
  model's free-wire compliance l/(E A): series compliance only adds to it, so the real loop is
  at most as fast as designed (stable on any arm) and merely slower on a softer one.
- `differential`: the differential offset u swept up (wire 1 in, wire 2 out) until a tension
  guard, down to the other guard, and back to u = 0, while the common loop holds the mean
  tension at `differential_common_n` (bending shortens both wire paths by the chord terms). Its
  gain uses the compliance measured in `equal` (the stiffest the wires can be: bending only
  adds). The sweep slows in proportion to the distance from the nearest guard, because at the
  joint stops the wires stiffen a hundredfold.
- `return`: u and w back to 0 (the pulley zero) at `return_rate_rad_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.control_types import ControlInput

PHASES = ("equal", "differential", "return")


@dataclass(frozen=True)
class ExperimentPlan:
    """Levels, rates and guards of the identification experiments (N, rad, s)."""

    equal_high_n: float = 8.0
    equal_low_n: float = 1.0
    differential_common_n: float = 5.5
    differential_high_n: float = 10.5
    differential_low_n: float = 1.0
    common_rate_n_per_s: float = 12.0
    common_bandwidth_hz: float = 5.0
    differential_rate_rad_s: float = 1.2
    slow_band_n: float = 3.0
    slowest_fraction: float = 0.01
    arrive_tolerance_n: float = 0.15
    return_rate_rad_s: float = 0.5
    travel_fraction: float = 0.9  # of pulley_travel_rad: the sweep turns round before it

    def validate(self, max_tension_n: float, min_tension_n: float) -> None:
        """Raise ValueError naming the first level outside the control limits."""
        for name in ("equal_high_n", "differential_high_n"):
            value = getattr(self, name)
            if value >= max_tension_n:
                raise ValueError(f"experiment {name} = {value} must be below max_tension_n "
                                 f"= {max_tension_n}")
        for name in ("equal_low_n", "differential_low_n"):
            value = getattr(self, name)
            if value <= min_tension_n:
                raise ValueError(f"experiment {name} = {value} must be above min_tension_n "
                                 f"= {min_tension_n}")


@dataclass(frozen=True)
class ProgramStatus:
    """Where the program is: phase name, leg index within it, done, progress 0..1."""

    phase: str
    leg: int
    done: bool
    progress: float


class ExperimentProgram:
    """The equal, differential and return experiments in sequence (state machine, pure).

    wire_compliance_m_per_n: the model's free-wire l/(E A), the lower bound of the real
    compliance (sets the first common-loop gain); pulley_radius_m; pulley_travel_rad.
    """

    def __init__(self, plan: ExperimentPlan, wire_compliance_m_per_n: float,
                 pulley_radius_m: float, pulley_travel_rad: float) -> None:
        self.plan = plan
        self.radius_m = pulley_radius_m
        self.travel_rad = plan.travel_fraction * pulley_travel_rad
        self.compliance_m_per_n = wire_compliance_m_per_n
        self.common_rad = 0.0
        self.differential_rad = 0.0
        self.phase_index = 0
        self.leg = 0
        self._setpoint_n: float | None = None
        self._direction = 1.0
        self._fit = _LineFit()
        self._elapsed_s = 0.0

    # -- status ------------------------------------------------------------------------------
    @property
    def status(self) -> ProgramStatus:
        done = self.phase_index >= len(PHASES)
        phase = "done" if done else PHASES[self.phase_index]
        legs_before = (0, 3, 6)[min(self.phase_index, 2)] if not done else 7
        progress = 1.0 if done else min(1.0, (legs_before + self.leg) / 7.0)
        return ProgramStatus(phase, self.leg, done, progress)

    @property
    def measured_compliance_m_per_n(self) -> float:
        """Reel-in per newton of the common ramp (m/N), as measured so far (NaN before)."""
        return self._fit.slope()

    # -- the cycle ---------------------------------------------------------------------------
    def offsets_rad(self, inputs: ControlInput, dt: float) -> tuple[float, float]:
        """This cycle's (common, differential) pulley offsets from the zero, rad."""
        self._elapsed_s += dt
        tension1, tension2 = (float(inputs.tension_n[0]), float(inputs.tension_n[1]))
        if inputs.tension_valid and self.phase_index < len(PHASES):
            phase = PHASES[self.phase_index]
            if phase == "equal":
                self._equal(tension1, tension2, inputs.pulley_angle_rad, dt)
            elif phase == "differential":
                self._differential(tension1, tension2, dt)
            else:
                self._return(dt)
        return self.common_rad, self.differential_rad

    def _next_phase(self) -> None:
        self.phase_index += 1
        self.leg = 0
        self._setpoint_n = None
        self._direction = 1.0

    def _common_loop(self, target_n: float, mean_n: float, dt: float) -> None:
        gain = 2.0 * math.pi * self.plan.common_bandwidth_hz * dt
        self.common_rad += gain * self.compliance_m_per_n / self.radius_m * (target_n - mean_n)

    def _equal(self, tension1: float, tension2: float, pulley_rad: tuple[float, float],
               dt: float) -> None:
        plan = self.plan
        mean_n = 0.5 * (tension1 + tension2)
        ends = (plan.equal_high_n, plan.equal_low_n, plan.differential_common_n)
        end_n = ends[self.leg]
        if self._setpoint_n is None:
            self._setpoint_n = mean_n
        step = plan.common_rate_n_per_s * dt
        self._setpoint_n += max(-step, min(step, end_n - self._setpoint_n))
        self._common_loop(self._setpoint_n, mean_n, dt)
        self._fit.add(0.5 * (pulley_rad[0] + pulley_rad[1]) * self.radius_m, mean_n)
        if abs(mean_n - end_n) <= plan.arrive_tolerance_n and self._setpoint_n == end_n:
            self.leg += 1
            if self.leg == len(ends):
                measured = self._fit.slope()
                # Bending can only add compliance: never below the free wire's own.
                if math.isfinite(measured):
                    self.compliance_m_per_n = max(self.compliance_m_per_n, measured)
                self._next_phase()

    def _differential(self, tension1: float, tension2: float, dt: float) -> None:
        plan = self.plan
        self._common_loop(plan.differential_common_n, 0.5 * (tension1 + tension2), dt)
        if self.leg == 2:  # back to u = 0: closes the loop
            step = plan.differential_rate_rad_s * dt
            self.differential_rad += max(-step, min(step, -self.differential_rad))
            if self.differential_rad == 0.0:
                self._next_phase()
            return
        up = self.leg == 0
        pulled, released = (tension1, tension2) if up else (tension2, tension1)
        margin_n = min(plan.differential_high_n - pulled, released - plan.differential_low_n)
        fraction = max(plan.slowest_fraction, min(1.0, margin_n / plan.slow_band_n))
        direction = 1.0 if up else -1.0
        self.differential_rad += direction * plan.differential_rate_rad_s * fraction * dt
        at_travel = abs(self.differential_rad) + abs(self.common_rad) >= self.travel_rad
        if margin_n <= plan.arrive_tolerance_n or at_travel:
            self.leg += 1

    def _return(self, dt: float) -> None:
        step = self.plan.return_rate_rad_s * dt
        self.differential_rad += max(-step, min(step, -self.differential_rad))
        self.common_rad += max(-step, min(step, -self.common_rad))
        if self.differential_rad == 0.0 and self.common_rad == 0.0:
            self._next_phase()


class _LineFit:
    """Running least-squares slope of y against x (enough for one on-line estimate)."""

    def __init__(self) -> None:
        self.count = 0
        self.sum_x = self.sum_y = self.sum_xx = self.sum_xy = 0.0

    def add(self, y: float, x: float) -> None:
        self.count += 1
        self.sum_x += x
        self.sum_y += y
        self.sum_xx += x * x
        self.sum_xy += x * y

    def slope(self) -> float:
        if self.count < 10:
            return math.nan
        spread = self.sum_xx - self.sum_x * self.sum_x / self.count
        if spread <= 1e-12:
            return math.nan
        return (self.sum_xy - self.sum_x * self.sum_y / self.count) / spread
