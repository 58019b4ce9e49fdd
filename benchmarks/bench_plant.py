"""Plant step cost against the loop period: `python benchmarks/bench_plant.py [--steps N]`.

One plant step = drive sub-steps + friction + the warm-started equilibrium solve + load-cell
samples (`Plant.step`), plus building that tick's frames (`Plant.outgoing`). The drives are
driven through their real command frames, so the arm moves as in closed loop. Prints a table
(median, p99, max in microseconds, and p99 as a share of the 2 ms / 1 ms loop periods).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from drivers.codec import DriveCommand, DriveControl, encode_drive_command, next_counter
from sim.config import load_sim_config
from sim.plant import Plant

SIM_YAML = Path(__file__).resolve().parent.parent / "configs" / "sim.yaml"
Setpoint = Callable[[float], tuple[float, float]]

CASES: dict[str, Setpoint] = {
    "hold (taut, still)": lambda t: (0.25, 0.2),
    "slow sweep 0.5 Hz": lambda t: (0.25 + 0.1 * math.sin(math.pi * t), 0.2),
    "fast sweep 5 Hz": lambda t: (0.25 + 0.05 * math.sin(10 * math.pi * t), 0.2),
}


def bench(setpoint: Setpoint, steps: int, period_s: float) -> np.ndarray:
    plant = Plant(load_sim_config(SIM_YAML))
    counters = [15, 15]
    samples = np.empty(steps)
    for i in range(steps + 200):
        now_s = (i + 1) * period_s
        control = DriveControl.ENABLE if now_s > 0.1 else DriveControl.DISABLE
        for index, frame_id in enumerate(plant.ids.drive_command):
            counters[index] = next_counter(counters[index])
            position = min(now_s / 0.2, 1.0) * setpoint(now_s)[index]
            plant.handle(encode_drive_command(frame_id, DriveCommand(
                position, 0.0, control, counters[index])), now_s)
        start = time.perf_counter()
        plant.step(now_s)
        plant.outgoing(now_s)
        if i >= 200:  # after start-up and the pretension ramp
            samples[i - 200] = time.perf_counter() - start
    return samples * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=5000)
    args = parser.parse_args()
    print(f"plant step (Plant.step + Plant.outgoing), {args.steps} steps per row, us")
    print(f"{'case':<22} {'tick':>6} {'median':>8} {'p99':>8} {'max':>8} "
          f"{'p99/2ms':>8} {'p99/1ms':>8}")
    for name, setpoint in CASES.items():
        for period_s in (0.001, 0.002):
            us = bench(setpoint, args.steps, period_s)
            p99 = float(np.percentile(us, 99))
            print(f"{name:<22} {period_s * 1e3:>4.0f}ms {np.median(us):8.1f} {p99:8.1f} "
                  f"{us.max():8.1f} {p99 / 2000:8.1%} {p99 / 1000:8.1%}")


if __name__ == "__main__":
    main()
