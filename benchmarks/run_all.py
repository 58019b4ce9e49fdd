"""Run the `main()` of every `benchmarks/bench_*.py`, in name order: `python -m benchmarks.run_all`.

Benchmarks print tables and never fail on a missed target (timings on a shared machine are
noisy); a benchmark that raises is reported and the others still run, and the exit status says
whether any raised.
"""

from __future__ import annotations

import importlib
import sys
import time
import traceback
from pathlib import Path

BENCHMARK_DIR = Path(__file__).resolve().parent


def benchmark_modules() -> list[str]:
    """Module names of the bench_*.py files beside this one, sorted."""
    return [f"benchmarks.{path.stem}" for path in sorted(BENCHMARK_DIR.glob("bench_*.py"))]


def main() -> int:
    failed: list[str] = []
    for name in benchmark_modules():
        start = time.perf_counter()
        try:
            status = importlib.import_module(name).main()
        except Exception:
            traceback.print_exc()
            status = 1
        if status:
            failed.append(name)
        print(f"-- {name}: {'failed' if status else 'done'} in "
              f"{time.perf_counter() - start:.1f} s\n")
    if failed:
        print(f"benchmarks that failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
