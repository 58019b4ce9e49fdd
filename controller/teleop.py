"""Teleoperation: jog rates and absolute targets -> a smooth, bounded tip-angle target. Pure."""

from __future__ import annotations

import math


class TargetGenerator:
    """Integrates a jog rate (or slews to an absolute target) into the tip-angle target.

    The commanded rate is clamped to +-max_rate and the actual rate slews at max_accel, so when
    jogging stops (deadman released, frames stale: the caller passes rate 0) the target stops
    within max_rate / max_accel seconds. The target never leaves [low, high].
    """

    def __init__(self, low_rad: float, high_rad: float, max_rate_rad_s: float,
                 max_accel_rad_s2: float, start_rad: float = 0.0) -> None:
        if not low_rad < high_rad:
            raise ValueError(f"need low_rad < high_rad, got {low_rad} and {high_rad}")
        self.low_rad = low_rad
        self.high_rad = high_rad
        self.max_rate_rad_s = max_rate_rad_s
        self.max_accel_rad_s2 = max_accel_rad_s2
        self.target_rad = min(high_rad, max(low_rad, start_rad))
        self.rate_rad_s = 0.0
        self.goal_rad: float | None = None

    def reset(self, start_rad: float) -> None:
        """Stand still at `start_rad` (clamped): after a zero, a fault or a reset."""
        self.target_rad = min(self.high_rad, max(self.low_rad, start_rad))
        self.rate_rad_s = 0.0
        self.goal_rad = None

    def set_goal(self, goal_rad: float) -> None:
        """An absolute target: slew to it at the jog limits (clamped to the range)."""
        if not math.isfinite(goal_rad):
            raise ValueError(f"goal_rad must be finite, got {goal_rad!r}")
        self.goal_rad = min(self.high_rad, max(self.low_rad, goal_rad))

    def update(self, jog_rate_rad_s: float, dt: float) -> float:
        """Advance by dt seconds with the operator's jog rate (0 when not jogging)."""
        if jog_rate_rad_s != 0.0:
            self.goal_rad = None  # jogging takes over from an absolute target
        wanted = max(-self.max_rate_rad_s, min(self.max_rate_rad_s, jog_rate_rad_s))
        if self.goal_rad is not None:
            wanted = self._rate_toward_goal(dt)
        step = self.max_accel_rad_s2 * dt
        self.rate_rad_s += max(-step, min(step, wanted - self.rate_rad_s))
        self.target_rad += self.rate_rad_s * dt
        if not self.low_rad <= self.target_rad <= self.high_rad:
            self.target_rad = min(self.high_rad, max(self.low_rad, self.target_rad))
            self.rate_rad_s = 0.0
        return self.target_rad

    def _rate_toward_goal(self, dt: float) -> float:
        """The fastest rate that still stops at the goal without overshoot."""
        assert self.goal_rad is not None
        distance = self.goal_rad - self.target_rad
        if abs(distance) < 1e-9:
            self.target_rad = self.goal_rad
            return 0.0
        # v^2 = 2 a d braking profile, and never more than the distance left this cycle.
        braking = math.sqrt(2.0 * self.max_accel_rad_s2 * abs(distance))
        speed = min(self.max_rate_rad_s, braking, abs(distance) / dt)
        return math.copysign(speed, distance)
