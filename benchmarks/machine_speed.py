"""A machine-speed yardstick measured in the same run as a benchmark, so its costs read as
multiples of it and hold on any machine (a core 5x slower makes both 5x slower).

The unit `speed_unit_us()` is the median time of a fixed workload shaped like this project's
hot paths: a loop of scalar float arithmetic and `math` calls over ten joints, a few attribute
reads and a small numpy product on 9-element arrays. On the fast instance behind the README's
figures (scipy `root` floor 31 µs) it is about 2 µs; measured 4.2 µs on one whose floor is
72 µs. `python -m benchmarks.machine_speed` prints it here.
"""

from __future__ import annotations

import math
import time

import numpy as np

_REPEATS = 2000
_ROUNDS = 7


class _State:
    __slots__ = ("a", "b")

    def __init__(self) -> None:
        self.a = 0.1
        self.b = 0.2


def _workload(state: _State, vector: np.ndarray, matrix: np.ndarray) -> float:
    total = 0.0
    for index in range(10):  # scalar Python over the joints
        angle = 0.01 * index + state.a
        total += math.sin(0.5 * angle) * state.b + math.cos(0.5 * angle)
    product = matrix @ vector  # small numpy, dominated by call overhead
    return total + float(product[0])


def speed_unit_us(repeats: int = _REPEATS, rounds: int = _ROUNDS) -> float:
    """Median µs of one workload call (best of `rounds` medians, to skip a noisy round)."""
    state, vector = _State(), np.linspace(0.0, 1.0, 9)
    matrix = np.eye(9)
    perf = time.perf_counter
    medians = []
    for _ in range(rounds):
        samples = np.empty(repeats)
        for index in range(repeats):
            start = perf()
            _workload(state, vector, matrix)
            samples[index] = perf() - start
        medians.append(float(np.median(samples)) * 1e6)
    return min(medians)


def in_units(cost_us: float, unit_us: float) -> str:
    """`cost_us` as a multiple of the machine unit, for a table column."""
    return f"{cost_us / unit_us:.1f}u"


def main() -> int:
    unit = speed_unit_us()
    print(f"machine speed unit: {unit:.2f} µs (fixed scalar-Python + small-numpy workload)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
