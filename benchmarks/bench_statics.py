"""Statics solver timings for N = 9 next to plain scipy.optimize on the same problems.

Run: `python -m benchmarks.bench_statics`. Not a test: timings on a shared 2-core machine are
noisy, so this prints medians and p99 and says whether the targets were met, but never fails.

- forward, cold: Exp. 2 (T1 = 10 N, T2 = 2 N, 1 N tip weight) from the straight arm, with the
  first joints landing on the lower stop and the last on the upper. Baseline: L-BFGS-B with the
  stop bounds on the same energy and analytic gradient (StaticsModel.energy / .gradient).
- forward, warm: the same case from the equilibrium at T1 = 9.9 N.
- inverse update: one control cycle of InverseStatics.update tracking a tip angle of
  45 deg + 15 deg sin(2 pi 0.5 Hz t) sampled at 1 kHz. Baseline: scipy.optimize.root (hybr,
  analytic Jacobian) on the same equations dV/dtheta = 0, a_N = target, from the same warm
  start (our previous solution).
"""

from __future__ import annotations

import functools
import importlib
import math
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy import optimize

from controller.config import load_arm_config
from controller.forward import forward_statics
from controller.inverse import InverseSolution, InverseStatics, Target
from controller.statics import StaticsModel, TipLoad

ARM_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "arm.yaml"
EXP2_TENSIONS_N = (10.0, 2.0)
EXP2_NEARBY_TENSIONS_N = (9.9, 2.0)
EXP2_LOAD = TipLoad(fey_n=-1.0)
CYCLE_HZ = 1000.0
TARGET_CENTRE_RAD = math.radians(45.0)
TARGET_AMPLITUDE_RAD = math.radians(15.0)
TARGET_FREQUENCY_HZ = 0.5
FORWARD_REPEATS = 400
INVERSE_CYCLES = 2000
BASELINE_CYCLES = 300  # scipy is ~100x slower per call; fewer samples keep the run short

INVERSE_MEDIAN_TARGET_US = 50.0
INVERSE_SPEEDUP_TARGET = 10.0
COLD_FORWARD_TARGET_US = 300.0


def _time_us(call: Callable[[], object], repeats: int) -> np.ndarray:
    """Wall time of each of `repeats` calls, µs (after two untimed warm-up calls)."""
    call()
    call()
    samples = np.empty(repeats)
    for index in range(repeats):
        start = time.perf_counter_ns()
        call()
        samples[index] = (time.perf_counter_ns() - start) * 1e-3
    return samples


def _stats(samples: np.ndarray) -> tuple[float, float]:
    return float(np.median(samples)), float(np.percentile(samples, 99))


def _header() -> list[str]:
    lines = [
        f"python {platform.python_version()}, numpy {np.__version__}, "
        f"machine {platform.machine()}, {os.cpu_count()} cpus",
        f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}",
    ]
    try:
        # Optional, and without type stubs: it reports the BLAS actually loaded at run time.
        threadpoolctl = importlib.import_module("threadpoolctl")
        for pool in threadpoolctl.threadpool_info():
            lines.append(f"blas: {pool.get('internal_api')} {pool.get('version')} "
                         f"threads={pool.get('num_threads')} arch={pool.get('architecture')}")
    except ImportError:
        # numpy's build record names the BLAS and the kernels it was built for.
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        lines.append(f"blas (numpy build): {blas.get('name')} {blas.get('version')}; "
                     f"{blas.get('openblas configuration', '')}".rstrip("; "))
    return lines


def _lbfgsb(model: StaticsModel, tensions: tuple[float, float], load: TipLoad,
            start: np.ndarray) -> np.ndarray:
    bounds = list(zip(model.lower_rad, model.upper_rad, strict=True))
    result = optimize.minimize(
        model.energy, start, args=(tensions, load), jac=model.gradient, method="L-BFGS-B",
        bounds=bounds, options={"gtol": 1e-10, "ftol": 1e-15, "maxiter": 1000},
    )
    theta: np.ndarray = result.x
    return theta


def bench_forward(model: StaticsModel) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """(label, ours µs, scipy µs, max |dtheta| rad) for the cold and the warm forward solve."""
    straight = np.zeros(model.link_count)
    nearby = forward_statics(model, EXP2_NEARBY_TENSIONS_N, EXP2_LOAD).theta_rad
    rows = []
    for label, start in (("forward cold (straight start), stops", straight),
                         ("forward warm (from T1 = 9.9 N), stops", nearby)):
        ours = forward_statics(model, EXP2_TENSIONS_N, EXP2_LOAD, start)
        theirs = _lbfgsb(model, EXP2_TENSIONS_N, EXP2_LOAD, start)
        difference = float(np.abs(ours.theta_rad - theirs).max())
        ours_us = _time_us(functools.partial(forward_statics, model, EXP2_TENSIONS_N,
                                             EXP2_LOAD, start), FORWARD_REPEATS)
        scipy_us = _time_us(functools.partial(_lbfgsb, model, EXP2_TENSIONS_N, EXP2_LOAD, start),
                            FORWARD_REPEATS // 4)
        rows.append((label, ours_us, scipy_us, difference))
        if label.startswith("forward cold"):
            sides = "".join("-0+"[side + 1] for side in ours.stop_side)
            print(f"  cold forward stop sides (joint 1..9): {sides}")
    return rows


def _target_rad(cycle: int) -> float:
    time_s = cycle / CYCLE_HZ
    return TARGET_CENTRE_RAD + TARGET_AMPLITUDE_RAD * math.sin(
        2.0 * math.pi * TARGET_FREQUENCY_HZ * time_s)


def _root_baseline(inverse: InverseStatics, previous: InverseSolution, target_rad: float,
                   load: TipLoad, analytic_jacobian: bool = True) -> optimize.OptimizeResult:
    """scipy.optimize.root on (theta, M): dV/dtheta = 0 and a_N - target = 0. Free joints
    only: the tracked motion stays clear of the stops (counted by the caller). Without
    `analytic_jacobian`, hybr builds its own by finite differences (scipy's default use) from
    a residual that computes no Hessian."""
    model = inverse.model
    n = model.link_count

    def residual(unknowns: np.ndarray) -> np.ndarray:
        theta, moment = unknowns[:n], float(unknowns[n])
        tensions = inverse.tensions_for_moment(moment)
        evaluation = model.evaluate(theta, tensions, load, with_hessian=False,
                                    with_energy=False)
        return np.append(evaluation.gradient, evaluation.tip_angle_rad - target_rad)

    def equations(unknowns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        theta, moment = unknowns[:n], float(unknowns[n])
        tensions = inverse.tensions_for_moment(moment)
        evaluation = model.evaluate(theta, tensions, load, with_energy=False)
        assert evaluation.hessian is not None
        residual = np.append(evaluation.gradient, evaluation.tip_angle_rad - target_rad)
        dt1, dt2 = inverse.tension_rates_for_moment(moment)
        jacobian = np.zeros((n + 1, n + 1))
        jacobian[:n, :n] = evaluation.hessian
        jacobian[:n, n] = model.tension_moment_derivative(theta, dt1, dt2)
        jacobian[n, :n] = 1.0
        return residual, jacobian

    start = np.append(previous.theta_rad, previous.moment_nm)
    if analytic_jacobian:
        result = optimize.root(equations, start, jac=True, method="hybr",
                               options={"xtol": 1e-12})
    else:
        result = optimize.root(residual, start, method="hybr", options={"xtol": 1e-12})
    return result


def _linear_root_floor_us() -> float:
    """scipy.optimize.root's own cost: hybr on a 10-unknown linear system with its exact
    Jacobian (4 residual and 1 Jacobian calls that cost next to nothing), µs median."""
    matrix = 2.0 * np.eye(10)
    start = np.full(10, 0.5 + 1e-6)

    def equations(unknowns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return matrix @ unknowns - 1.0, matrix

    samples = _time_us(lambda: optimize.root(equations, start, jac=True, method="hybr",
                                             options={"xtol": 1e-12}), FORWARD_REPEATS)
    return float(np.median(samples))


def bench_inverse_update(
    arm_path: Path,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, int]:
    """(ours µs per cycle, scipy µs per cycle with analytic and with finite-difference
    Jacobian, max |dtheta| rad vs either baseline, max |tip angle error| rad, cycles with a
    joint at a stop)."""
    arm = load_arm_config(arm_path)
    inverse = InverseStatics(arm)
    load = TipLoad()
    solution = inverse.solve(Target.tip_angle(_target_rad(0)), load)
    ours_us = np.empty(INVERSE_CYCLES)
    scipy_us = np.empty(BASELINE_CYCLES)
    scipy_fd_us = np.empty(BASELINE_CYCLES)
    calls = np.empty((BASELINE_CYCLES, 3))
    worst_difference = 0.0
    worst_tip_error = 0.0
    at_stop_cycles = 0
    baseline_every = INVERSE_CYCLES // BASELINE_CYCLES
    for cycle in range(1, INVERSE_CYCLES + 1):
        target = Target.tip_angle(_target_rad(cycle))
        start = time.perf_counter_ns()
        updated = inverse.update(solution, target, load)
        ours_us[cycle - 1] = (time.perf_counter_ns() - start) * 1e-3
        at_stop_cycles += int(np.any(updated.stop_side != 0))
        if cycle % baseline_every == 0 and cycle // baseline_every <= BASELINE_CYCLES:
            sample = cycle // baseline_every - 1
            start = time.perf_counter_ns()
            theirs = _root_baseline(inverse, solution, target.value[0], load)
            scipy_us[sample] = (time.perf_counter_ns() - start) * 1e-3
            start = time.perf_counter_ns()
            theirs_fd = _root_baseline(inverse, solution, target.value[0], load, False)
            scipy_fd_us[sample] = (time.perf_counter_ns() - start) * 1e-3
            calls[sample] = (theirs.nfev, theirs.njev, theirs_fd.nfev)
            worst_difference = max(worst_difference,
                                   float(np.abs(updated.theta_rad - theirs.x[:-1]).max()),
                                   float(np.abs(updated.theta_rad - theirs_fd.x[:-1]).max()))
        worst_tip_error = max(worst_tip_error, abs(updated.tip.angle_rad - target.value[0]))
        solution = updated
    median_calls = np.median(calls, axis=0)
    print(f"  scipy calls per cycle (median): analytic: {median_calls[0]:g} residual + "
          f"{median_calls[1]:g} Jacobian; finite differences: {median_calls[2]:g} residual")
    return ours_us, scipy_us, scipy_fd_us, worst_difference, worst_tip_error, at_stop_cycles


def print_cost_anatomy(arm_path: Path) -> None:
    """What one statics evaluation costs, and scipy's own floor, to read the ratio by."""
    inverse = InverseStatics(load_arm_config(arm_path))
    model, load = inverse.model, TipLoad()
    solution = inverse.solve(Target.tip_angle(_target_rad(0)), load)
    tensions = inverse.tensions_for_moment(solution.moment_nm)
    residual_us = np.median(_time_us(functools.partial(
        model.evaluate, solution.theta_rad, tensions, load, False, False), FORWARD_REPEATS))
    jacobian_us = np.median(_time_us(functools.partial(
        model.evaluate, solution.theta_rad, tensions, load, True, False), FORWARD_REPEATS))
    print(f"  one statics evaluation: gradient {residual_us:.1f} µs, gradient + Hessian "
          f"{jacobian_us:.1f} µs; scipy.optimize.root's own floor (hybr, 10 linear "
          f"unknowns, exact Jacobian): {_linear_root_floor_us():.1f} µs")


def _verdict(met: bool) -> str:
    return "met" if met else "NOT met"


def main() -> int:
    print("== bench_statics: N = 9, paper's arm (configs/arm.yaml) ==")
    for line in _header():
        print(f"  {line}")
    model = StaticsModel(load_arm_config(ARM_CONFIG))
    forward_rows = bench_forward(model)
    ours_inv, scipy_inv, scipy_fd, inv_difference, tip_error, at_stop = bench_inverse_update(
        ARM_CONFIG)
    print_cost_anatomy(ARM_CONFIG)
    print(f"  inverse update: {INVERSE_CYCLES} cycles, tip angle 45 deg +- 15 deg at 0.5 Hz, "
          f"1 kHz; worst tip-angle error vs target {tip_error:.2e} rad; "
          f"cycles with a joint at a stop: {at_stop}")
    print()
    print(f"  {'case':<40} {'ours med':>9} {'ours p99':>9} {'scipy med':>10} {'scipy p99':>10} "
          f"{'ratio':>7} {'max|dθ| rad':>12}")
    rows = [*forward_rows,
            ("inverse update (1 cycle)", ours_inv, scipy_inv, inv_difference),
            ("  same, scipy with finite-diff. Jacobian", ours_inv, scipy_fd, inv_difference)]
    medians: dict[str, tuple[float, float]] = {}
    for label, ours, theirs, difference in rows:
        ours_median, ours_p99 = _stats(ours)
        scipy_median, scipy_p99 = _stats(theirs)
        medians[label] = (ours_median, scipy_median)
        print(f"  {label:<40} {ours_median:>7.1f}µs {ours_p99:>7.1f}µs {scipy_median:>8.1f}µs "
              f"{scipy_p99:>8.1f}µs {scipy_median / ours_median:>6.1f}x {difference:>12.2e}")
    print()
    cold_median = medians[forward_rows[0][0]][0]
    inverse_median, inverse_scipy = medians["inverse update (1 cycle)"]
    speedup = inverse_scipy / inverse_median
    print(f"  target: inverse update median <= {INVERSE_MEDIAN_TARGET_US:g} µs: "
          f"{inverse_median:.1f} µs, {_verdict(inverse_median <= INVERSE_MEDIAN_TARGET_US)}")
    fd_speedup = float(np.median(scipy_fd)) / inverse_median
    # Judged against the stronger baseline (analytic Jacobian); the other is shown for scale.
    print(f"  target: inverse update >= {INVERSE_SPEEDUP_TARGET:g}x faster than scipy "
          f"(analytic Jacobian): {speedup:.1f}x, {_verdict(speedup >= INVERSE_SPEEDUP_TARGET)}"
          f" (vs finite-difference Jacobian: {fd_speedup:.1f}x)")
    print(f"  target: cold forward with stops median <= {COLD_FORWARD_TARGET_US:g} µs: "
          f"{cold_median:.1f} µs, {_verdict(cold_median <= COLD_FORWARD_TARGET_US)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
