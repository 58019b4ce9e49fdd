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
  adds). The arm's differential stiffness K = d(T1 - T2)/du grows a hundredfold from free
  bending to all joints at their stops, and the last joint reaching its stop makes it jump
  faster than any loop can react, so the sweep slows as K grows: speed = top speed x
  (K_softest / K)^1.5, K measured over the last `STIFFNESS_TRAVEL_RAD` of travel and K_softest
  the smallest seen in the leg. With one joint left free (K ~ 9 K_softest) that is 1/27 of the
  top speed, slow enough for the tension guard to catch the final jump. On top, the speed
  keeps d(T1 - T2)/dt below `tension_rate_n_per_s` (+2 % per cycle below it, -20 % above)
  and slows in proportion to the distance from the nearest guard.
- `return`: u and w back to 0 (the pulley zero) at `return_rate_rad_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.control_types import ControlInput

PHASES = ("equal", "differential", "return")
RATE_WINDOW = 10  # cycles over which the tension rate is measured (noise / window)
STIFFNESS_TRAVEL_RAD = 0.03  # differential travel over which K is measured
STIFFNESS_POWER = 1.0
SMOOTHING_CYCLES = 5  # tension difference averaged before K is measured (noise)
SPEED_UP, SLOW_DOWN = 1.02, 0.8  # per cycle, below / above the tension rate


@dataclass(frozen=True)
class ExperimentPlan:
    """Levels, rates and guards of the identification experiments (N, rad, s)."""

    equal_high_n: float = 8.0
    equal_low_n: float = 1.0
    differential_common_n: float = 6.0
    differential_high_n: float = 11.0
    differential_low_n: float = 1.5
    common_rate_n_per_s: float = 12.0
    common_bandwidth_hz: float = 5.0
    differential_rate_rad_s: float = 1.2
    slow_band_n: float = 3.0
    slowest_fraction: float = 0.01
    tension_rate_n_per_s: float = 20.0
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
        self._speed_rad_s = plan.slowest_fraction * plan.differential_rate_rad_s
        self._recent_difference_n: list[float] = []
        self._stiffness = _StiffnessMeter()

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

    def _next_leg(self) -> None:
        self.leg += 1
        self._stiffness = _StiffnessMeter()

    def _sweep_speed(self, difference_n: float, dt: float, limit_rad_s: float) -> float:
        """Pulley speed that keeps d(T1 - T2)/dt near the plan's rate (AIMD, see module)."""
        recent = self._recent_difference_n
        recent.append(difference_n)
        if len(recent) > RATE_WINDOW:
            recent.pop(0)
        rate = abs(recent[-1] - recent[0]) / (dt * max(len(recent) - 1, 1))
        factor = SLOW_DOWN if rate > self.plan.tension_rate_n_per_s else SPEED_UP
        slowest = self.plan.slowest_fraction * self.plan.differential_rate_rad_s
        ratio = self._stiffness.softening(self.differential_rad, difference_n)
        limit_rad_s *= ratio**STIFFNESS_POWER
        self._speed_rad_s = max(slowest, min(limit_rad_s, self._speed_rad_s * factor))
        return self._speed_rad_s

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
            speed = self._sweep_speed(tension1 - tension2, dt, plan.differential_rate_rad_s)
            step = speed * dt
            self.differential_rad += max(-step, min(step, -self.differential_rad))
            if self.differential_rad == 0.0:
                self._next_phase()
            return
        up = self.leg == 0
        pulled, released = (tension1, tension2) if up else (tension2, tension1)
        margin_n = min(plan.differential_high_n - pulled, released - plan.differential_low_n)
        fraction = max(plan.slowest_fraction, min(1.0, margin_n / plan.slow_band_n))
        speed = self._sweep_speed(tension1 - tension2, dt,
                                  plan.differential_rate_rad_s * fraction)
        direction = 1.0 if up else -1.0
        self.differential_rad += direction * speed * dt
        at_travel = abs(self.differential_rad) + abs(self.common_rad) >= self.travel_rad
        if margin_n <= plan.arrive_tolerance_n or at_travel:
            self._next_leg()

    def _return(self, dt: float) -> None:
        step = self.plan.return_rate_rad_s * dt
        self.differential_rad += max(-step, min(step, -self.differential_rad))
        self.common_rad += max(-step, min(step, -self.common_rad))
        if self.differential_rad == 0.0 and self.common_rad == 0.0:
            self._next_phase()


class _StiffnessMeter:
    """K = |d(T1 - T2)/du| over the last STIFFNESS_TRAVEL_RAD of differential travel (N/rad),
    on a tension difference averaged over SMOOTHING_CYCLES; `softening` is K_softest / K."""

    def __init__(self) -> None:
        self.history: list[tuple[float, float]] = []
        self.recent: list[float] = []
        self.softest = math.inf

    def softening(self, differential_rad: float, difference_n: float) -> float:
        self.recent.append(difference_n)
        if len(self.recent) > SMOOTHING_CYCLES:
            self.recent.pop(0)
        smoothed = sum(self.recent) / len(self.recent)
        history = self.history
        history.append((differential_rad, smoothed))
        while len(history) > 2 and abs(differential_rad - history[1][0]) >= STIFFNESS_TRAVEL_RAD:
            history.pop(0)
        travel = abs(differential_rad - history[0][0])
        if travel < STIFFNESS_TRAVEL_RAD:
            return 1.0
        stiffness = max(abs(smoothed - history[0][1]) / travel, 1e-9)
        self.softest = min(self.softest, stiffness)
        return min(1.0, self.softest / stiffness)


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
