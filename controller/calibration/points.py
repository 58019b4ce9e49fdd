"""From recorded cycles to fit points: block averages with each wire's direction of travel.

A point is the mean of `block` consecutive cycles of one experiment leg (the quasi-static arm
makes a short mean as good as a sample, with sqrt(block) less noise). Each wire's direction is
the sign of its reel-in over the block: +1 reeling in (the load cell, on the motor side of the
routing, reads more than the arm feels), -1 paying out. Points within `settle_m` of wire travel
after a wire turned round are dropped in the differential sweep: there the friction is still
turning over (pre-sliding) and neither direction describes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.kinematics import FloatArray


@dataclass(frozen=True)
class CalibrationSample:
    """One cycle of an experiment: time (s), phase, leg, cell tensions (N), pulleys (rad)."""

    time_s: float
    phase: str
    leg: int
    tension_n: tuple[float, float]
    pulley_rad: tuple[float, float]


@dataclass(frozen=True)
class FitPoints:
    """Fit points of one experiment, M of them.

    tension_n (M, 2) cell tensions; reel_in_m (M, 2) pulley angle x radius (an unknown
    constant per wire from the true zero); direction (M, 2) +1 reel-in / -1 pay-out;
    time_s (M,); experiment: name; tension_std_n, reel_in_std_m: the noise of one point,
    measured from the scatter within the blocks; common_only: only the mean reel-in of the two
    wires is fitted (the equal sweep: its differential is the friction-held shape, which that
    experiment does not move and so cannot describe).
    """

    experiment: str
    time_s: FloatArray
    tension_n: FloatArray
    reel_in_m: FloatArray
    direction: FloatArray
    tension_std_n: float
    reel_in_std_m: float
    common_only: bool = False

    @property
    def count(self) -> int:
        return int(self.time_s.size)


def fit_points(samples: Sequence[CalibrationSample], experiment: str, radius_m: float,
               block: int = 10, settle_m: float = 0.0, common_only: bool = False,
               max_points: int | None = None) -> FitPoints:
    """Block means of the samples of `experiment` (legs never mixed in one block); blocks grow
    beyond `block` cycles where that keeps the points under `max_points` (the fit's cost)."""
    rows = [s for s in samples if s.phase == experiment]
    if max_points is not None:
        block = max(block, -(-len(rows) // max_points))
    times, tensions, reel_ins, directions, tension_var, reel_var = [], [], [], [], [], []
    # The start of an experiment is a turn too: the friction still holds the previous one's.
    travel_since_turn = np.zeros(2)
    last_direction = np.zeros(2)
    start = 0
    while start + block <= len(rows):
        chunk = rows[start:start + block]
        if chunk[0].leg != chunk[-1].leg:
            start += next(i for i, s in enumerate(chunk) if s.leg != chunk[0].leg)
            continue
        start += block
        tension = np.array([s.tension_n for s in chunk])
        reel_in = np.array([s.pulley_rad for s in chunk]) * radius_m
        step = reel_in[-1] - reel_in[0]
        direction = np.where(step > 0.0, 1.0, np.where(step < 0.0, -1.0, last_direction))
        turned = (direction != last_direction) & (last_direction != 0.0)
        travel_since_turn = np.where(turned, 0.0, travel_since_turn) + np.abs(step)
        last_direction = direction
        if np.any(direction == 0.0) or np.any(travel_since_turn < settle_m):
            continue
        times.append(float(np.mean([s.time_s for s in chunk])))
        tensions.append(tension.mean(axis=0))
        reel_ins.append(reel_in.mean(axis=0))
        directions.append(direction)
        tension_var.append(_detrended_variance(tension))
        reel_var.append(_detrended_variance(reel_in))
    if not times:
        raise ValueError(f"experiment {experiment!r} recorded no usable points "
                         f"({len(rows)} cycles)")
    # Noise of a block mean: the within-block scatter (about a straight line) / sqrt(block).
    tension_std = float(np.sqrt(np.mean(tension_var) / block))
    reel_std = float(np.sqrt(np.mean(reel_var) / block))
    return FitPoints(experiment, np.array(times), np.array(tensions), np.array(reel_ins),
                     np.array(directions), tension_std, reel_std, common_only)


def _detrended_variance(values: FloatArray) -> float:
    """Mean variance of each column about its least-squares line (ramps are not noise)."""
    index = np.arange(values.shape[0], dtype=np.float64)
    index -= index.mean()
    slope = (index @ (values - values.mean(axis=0))) / max(float(index @ index), 1e-12)
    residual = values - values.mean(axis=0) - np.outer(index, slope)
    mean_square = float(np.mean(residual**2))
    rows: int = values.shape[0]
    return mean_square * rows / max(rows - 2, 1)
