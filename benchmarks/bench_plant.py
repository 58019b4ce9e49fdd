"""Plant step cost against the loop period: `python -m benchmarks.bench_plant [--steps N]`.

One plant step = drive sub-steps + friction + the warm-started equilibrium solve + load-cell
samples + the truth snapshot (`Plant.step`), plus building that tick's frames
(`Plant.outgoing`). The drives are driven through their real command frames, so the arm moves
as in closed loop. Prints a table per case and tick: median, p99 and max in µs of wall time,
p99 of the tick's CPU time (the thread's: on this shared machine the wall p99 mostly counts
the slices other processes took), median and CPU p99 as multiples of the machine-speed unit
measured in the same run (`benchmarks.machine_speed`, "u"), wall p99 as a share of the tick.
Each case runs twice, side by side: with the plant's scalar solve (`CoupledArm.solve`, as
shipped) and with the dense projected Newton it replaced (`CoupledArm.solve_reference`), so
the solver's share shows in one run.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from benchmarks.machine_speed import in_units, speed_unit_us
from drivers.wirearm_codec import DriveControl, encode_drive_command_fields, next_counter
from sim.config import load_sim_config
from sim.plant import Plant

SIM_YAML = Path(__file__).resolve().parent.parent / "configs" / "sim.yaml"
Setpoint = Callable[[float], tuple[float, float]]
WARM_UP_STEPS = 200  # start-up and the pretension ramp, not timed

CASES: dict[str, Setpoint] = {
    "hold (taut, still)": lambda t: (0.25, 0.2),
    "slow sweep 0.5 Hz": lambda t: (0.25 + 0.1 * math.sin(math.pi * t), 0.2),
    "fast sweep 5 Hz": lambda t: (0.25 + 0.05 * math.sin(10 * math.pi * t), 0.2),
}
SOLVERS = ("scalar", "dense")


def bench(setpoint: Setpoint, steps: int, period_s: float, solver: str = "scalar"
          ) -> tuple[np.ndarray, np.ndarray]:
    """(wall µs, CPU µs) of `Plant.step` + `Plant.outgoing` for `steps` ticks after the
    warm-up."""
    plant = Plant(load_sim_config(SIM_YAML))
    if solver == "dense":
        plant.arm.solve = plant.arm.solve_reference  # type: ignore[method-assign]
    counters = [15, 15]
    samples = np.empty(steps)
    cpu_samples = np.empty(steps)
    perf, cpu = time.perf_counter, time.thread_time
    for i in range(steps + WARM_UP_STEPS):
        now_s = (i + 1) * period_s
        control = DriveControl.ENABLE if now_s > 0.1 else DriveControl.DISABLE
        for index, frame_id in enumerate(plant.ids.drive_command):
            counters[index] = next_counter(counters[index])
            position = min(now_s / 0.2, 1.0) * setpoint(now_s)[index]
            plant.handle(encode_drive_command_fields(frame_id, position, 0.0, control,
                                                     counters[index]), now_s)
        cpu_start = cpu()
        start = perf()
        plant.step(now_s)
        plant.outgoing(now_s)
        end = perf()
        if i >= WARM_UP_STEPS:
            cpu_samples[i - WARM_UP_STEPS] = cpu() - cpu_start
            samples[i - WARM_UP_STEPS] = end - start
    return samples * 1e6, cpu_samples * 1e6


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--ticks", default="1,2", help="plant ticks to run, ms (default 1,2)")
    args = parser.parse_args(argv)
    periods_s = [float(text) * 1e-3 for text in args.ticks.split(",")]
    unit_us = speed_unit_us()
    print(f"== bench_plant: Plant.step + Plant.outgoing, {args.steps} steps per row ==")
    print(f"  machine speed unit: {unit_us:.2f} µs (u), measured in this run; times in µs")
    print(f"  {'case':<22} {'tick':>5} {'solve':>6} {'median':>8} {'p99':>8} {'cpu p99':>8} "
          f"{'max':>8} {'median':>7} {'cpu p99':>7} {'p99/tick':>8}")
    medians: dict[tuple[str, float, str], float] = {}
    for name, setpoint in CASES.items():
        for period_s in periods_s:
            for solver in SOLVERS:
                us, cpu_us = bench(setpoint, args.steps, period_s, solver)
                median, p99 = float(np.median(us)), float(np.percentile(us, 99))
                cpu_p99 = float(np.percentile(cpu_us, 99))
                medians[name, period_s, solver] = median
                print(f"  {name:<22} {period_s * 1e3:>3.0f}ms {solver:>6} {median:8.1f} "
                      f"{p99:8.1f} {cpu_p99:8.1f} {us.max():8.1f} "
                      f"{in_units(median, unit_us):>7} {in_units(cpu_p99, unit_us):>7} "
                      f"{p99 / (period_s * 1e6):8.1%}")
    ratios = [medians[name, period, "dense"] / medians[name, period, "scalar"]
              for name, period, solver in medians if solver == "scalar"]
    print(f"  dense / scalar solve, tick median: {min(ratios):.1f}x to {max(ratios):.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
