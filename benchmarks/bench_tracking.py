"""Tip tracking across the plant family, before and after: `python -m benchmarks.bench_tracking`.

For every plant of `sim.variants.FAMILY` plus a few drawn from `sampled_family` (plants nobody
tuned on), and every jog script below, one lock-step run with the shipped, uncalibrated
configs (`configs/arm.yaml`, `configs/control.yaml`) for each law:
- before: the original control law (friction compensation, load observer, gain scheduling,
  the presliding gain and the slack take-up off: the slow 0.5 Hz tip loop on the
  wire-kinematic estimate);
- after: the shipped control law.
Columns (RUN cycles; truth only scores, the controller never sees it): tip RMS and max error
of the target against the simulated truth (rad), tension RMS error per wire (N), chatter per
wire (measured tension minus its own 25 ms moving average, RMS, N), the lowest and highest
measured tension (N) and the final state; and, because a weight hung at once is a step no
law can meet in zero time, tip and tension RMS again without the 0.5 s after the weight hangs
(`~hang`). Targets (issue 14): tip RMS <= 0.03 rad, max <= 0.10
rad, tension RMS <= 0.08 N, chatter <= 0.02 N, no fault, no slack wire. A lock-step run of
14 s costs ~10-25 s here; `--plants` and `--scripts` pick a subset.

`--calibrated`: per plant, `wirearm calibrate --lockstep` on it first (unloaded, once per run:
benchmarks.tracking_calibration), then the shipped law with the shipped configs (`uncal`) and
with the calibrated ones (`cal`); the columns add the wire estimate's RMS error against the
truth (`est`) and the control error target - estimate (`ctl`). Issue 14's target there: tip
RMS <= 0.02 rad (docs/calibration.md, "What calibration buys"). `--seed` picks the sampled
plants' seed (15, 16: plants nobody tuned on).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from benchmarks.tracking_calibration import (
    PROTRACTOR_RESOLUTION_DEG,
    PlantCalibration,
    calibrate_plant,
)
from controller.config import ArmConfig, load_arm_config
from controller.config.paths import default_config_path
from controller.control_config import ControlConfig, load_control_config
from controller.control_law import ControlInput, ControlOutput, Mode, TensionController
from drivers import load_bus_config
from drivers.config import FrameIds
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from firmware_host.apps.demo import DemoSettings, run_demo, summarize
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.state_machine import State
from sim.config import load_sim_config
from sim.variants import FAMILY, PlantVariant, apply_variant, sampled_family

DURATION_S = 14.0
SCRIPTS: dict[str, str] = {
    # Slow and fast jogs both ways with holds between (the jog rate limit is 0.5 rad/s).
    "jogs": """
wait 2.0
jog 0.15 for 2.0
wait 1.0
jog 0.5 for 1.5
wait 1.0
jog -0.5 for 2.0
wait 1.0
jog -0.15 for 1.5
wait 2.0
""",
    # Absolute targets across the range, each held.
    "targets": """
wait 2.0
target 20deg
wait 2.5
target -40deg
wait 3.0
target 50deg
wait 3.0
target 0deg
wait 3.5
""",
}
SETTLE_S = 0.5
LIMITS = {"tip_rms": 0.03, "tip_max": 0.10, "tension_rms": 0.08, "chatter": 0.02}
CALIBRATED_TIP_RMS = 0.02  # issue 14's target with configs from `wirearm calibrate`


def before_law(control: ControlConfig) -> ControlConfig:
    """The original control law: every new part off."""
    return dataclasses.replace(control, friction_compensation_enabled=False,
                               load_observer_enabled=False,
                               tension_gain_schedule_enabled=False,
                               presliding_gain_enabled=False, slack_take_up_rad_s=0.0,
                               zero_pose_anchor_enabled=False,
                               series_compliance_estimate_enabled=False)


@dataclass(frozen=True)
class Row:
    plant: str
    script: str
    law: str
    tip_rms: float
    tip_max: float
    tension_rms: tuple[float, float]
    chatter: tuple[float, float]
    min_tension: float
    max_tension: float
    tip_rms_settled: float
    tension_rms_settled: float
    final_state: str
    wall_s: float
    estimate_rms: float = math.nan  # wire-kinematic tip estimate minus truth
    control_rms: float = math.nan   # target minus that estimate (what the loops see)

    def meets(self) -> bool:
        return (self.tip_rms <= LIMITS["tip_rms"] and self.tip_max <= LIMITS["tip_max"]
                and max(self.tension_rms) <= LIMITS["tension_rms"]
                and max(self.chatter) <= LIMITS["chatter"] and self.final_state == "RUN"
                and self.min_tension > 0.5)

    def line(self) -> str:
        return (f"{self.plant:<22} {self.script:<8} {self.law:<6} {self.tip_rms:7.4f} "
                f"{self.tip_max:7.3f} {self.tension_rms[0]:6.3f}/{self.tension_rms[1]:5.3f} "
                f"{self.chatter[0]:6.3f}/{self.chatter[1]:5.3f} {self.min_tension:5.2f} "
                f"{self.max_tension:6.2f} {self.tip_rms_settled:7.4f} "
                f"{self.tension_rms_settled:6.3f} {self.estimate_rms:7.4f} "
                f"{self.control_rms:7.4f} {self.final_state:<6} "
                f"{'yes' if self.meets() else 'no':<4}{self.wall_s:5.0f}")


HEADER = (f"{'plant':<22} {'script':<8} {'law':<6} {'tipRMS':>7} {'tipMax':>7} "
          f"{'T RMS 1/2 (N)':>12} {'chatter 1/2':>12} {'minT':>5} {'maxT':>6} "
          f"{'~hang tip':>7} {'T':>6} {'est':>7} {'ctl':>7} "
          f"{'final':<6} {'ok':<4}{'wall':>5}")


def run_one(variant: PlantVariant, script: str, control: ControlConfig,
            arm: ArmConfig | None = None) -> dict[str, object]:
    """One lock-step run of `script` on `variant`; `arm` the controller's model (default the
    shipped `configs/arm.yaml`, which also defines the plant's truth through the variant)."""
    model = load_arm_config(default_config_path("arm.yaml"))
    sim = apply_variant(load_sim_config(default_config_path("sim.yaml")), model, variant)
    arm = arm or model
    settings = DemoSettings(duration_s=DURATION_S, lockstep=True, script=script,
                            tip_weight=None)
    result = run_demo(settings, arm, control, load_bus_config(default_config_path("bus.yaml")), sim)
    summary = summarize(result, settings)
    running = [m for s in result.samples if s.state is State.RUN
               for m in s.measured_n if m is not None]
    summary["min_run_tension_n"] = min(running) if running else math.nan
    hang_s = variant.tip_mass_at_s if variant.tip_mass_kg > 0.0 else math.inf
    settled = [s for s in result.samples if s.state is State.RUN
               and not hang_s <= s.time_s < hang_s + SETTLE_S]
    tip = [(s.target_rad - s.truth_rad) ** 2 for s in settled]
    tension = [(d - m) ** 2 for s in settled for d, m in zip(s.desired_n, s.measured_n,
                                                                strict=True) if m is not None]
    summary["settled"] = (math.sqrt(sum(tip) / len(tip)) if tip else math.nan,
                          math.sqrt(sum(tension) / len(tension)) if tension else math.nan)
    control_error = [(s.target_rad - s.estimate_rad) ** 2 for s in result.samples
                     if s.state is State.RUN and math.isfinite(s.estimate_rad)]
    summary["control_rms"] = (math.sqrt(sum(control_error) / len(control_error))
                              if control_error else math.nan)
    return summary


def _pair(value: object) -> tuple[float, float]:
    assert isinstance(value, list) and len(value) == 2
    return tuple(math.nan if v is None else float(v) for v in value)  # type: ignore[return-value]


def measure(variant: PlantVariant, script_name: str, law: str,
            control: ControlConfig, arm: ArmConfig | None = None) -> Row:
    start = time.perf_counter()
    summary = run_one(variant, SCRIPTS[script_name], control, arm)
    tip_rms, tip_max = summary["tip_angle_rms_error_rad"], summary["tip_angle_max_error_rad"]
    max_tension = summary["max_tension_n"]
    return Row(variant.name, script_name, law,
               float(tip_rms) if isinstance(tip_rms, float) else math.nan,
               float(tip_max) if isinstance(tip_max, float) else math.nan,
               _pair(summary["tension_rms_error_n"]), _pair(summary["tension_chatter_n"]),
               float(summary["min_run_tension_n"]),  # type: ignore[arg-type]
               float(max_tension) if isinstance(max_tension, float) else math.nan,
               *_pair(list(summary["settled"])),  # type: ignore[call-overload]
               str(summary["final_state"]), time.perf_counter() - start,
               _number(summary["tip_estimate_rms_error_rad"]), _number(summary["control_rms"]))


def _number(value: object) -> float:
    return float(value) if isinstance(value, float | int) else math.nan


def recorded_inputs(control: ControlConfig, seconds: float = 6.0) -> list[ControlInput]:
    """The control law's inputs of one closed-loop run (the shipped plant, the jog script),
    taken by wrapping this run's own law's `update`."""
    arm = load_arm_config(default_config_path("arm.yaml"))
    sim = apply_variant(load_sim_config(default_config_path("sim.yaml")), arm, FAMILY[0])
    frames = list(scheduled_frames(parse_jog_script(SCRIPTS["jogs"]), OperatorFrames(
        FrameIds(load_bus_config(default_config_path("bus.yaml"))))))
    inputs: list[ControlInput] = []
    with LockstepLoop(arm, control, load_bus_config(default_config_path("bus.yaml")), sim,
                      operator_frames=frames) as loop:
        law = loop.executive.controller
        update = law.update

        def recording(values: ControlInput, dt: float) -> ControlOutput:
            inputs.append(values)
            return update(values, dt)

        law.update = recording  # type: ignore[method-assign,assignment]
        loop.run(seconds)
    return inputs


def update_cost_us(control: ControlConfig, inputs: Sequence[ControlInput],
                   repeats: int = 3) -> tuple[float, float]:
    """Median and p99 (us) of TRACK updates, replaying `inputs` into a fresh law (the best of
    `repeats` passes per cycle: the machine is shared)."""
    arm = load_arm_config(default_config_path("arm.yaml"))
    best: list[float] = []
    for _ in range(repeats):
        law = TensionController(arm, control)
        times: list[float] = []
        for values in inputs:
            if values.mode is Mode.TRACK and not law.zeroed:
                law.take_zero()
            start = time.perf_counter()
            law.update(values, control.period_s)
            if values.mode is Mode.TRACK:
                times.append(time.perf_counter() - start)
        best = times if not best else [min(a, b) for a, b in zip(best, times, strict=True)]
    ordered = sorted(best)
    return (1e6 * ordered[len(ordered) // 2], 1e6 * ordered[int(0.99 * (len(ordered) - 1))])


def with_keys(control: ControlConfig, settings: Sequence[str]) -> ControlConfig:
    """`control` with KEY=VALUE settings (booleans true/false, else numbers)."""
    changes: dict[str, object] = {}
    for setting in settings:
        key, _, text = setting.partition("=")
        if not hasattr(control, key):
            raise SystemExit(f"--set: no control key {key!r}")
        changes[key] = {"true": True, "false": False}.get(text.lower())
        if changes[key] is None:
            changes[key] = float(text)
    return dataclasses.replace(control, **changes)  # type: ignore[arg-type]


def plants(sampled: int, seed: int = 14) -> list[PlantVariant]:
    return [*FAMILY, *sampled_family(sampled, seed=seed)]


def run_calibrated(chosen: Sequence[PlantVariant], scripts: Sequence[str],
                   shipped: ControlConfig, settings: Sequence[str],
                   zero_from_experiments: bool = False) -> list[Row]:
    """Per plant: `wirearm calibrate --lockstep` on it (unloaded, once), then every script
    with the shipped configs (`uncal`) and with the calibrated ones (`cal`), `settings`
    applied to both control configs."""
    rows: list[Row] = []
    calibrations: dict[str, PlantCalibration] = {}
    with tempfile.TemporaryDirectory(prefix="wirearm-cal-") as root:
        for variant in chosen:
            if variant.name not in calibrations:
                calibrations[variant.name] = calibrate_plant(
                    variant, Path(root) / variant.name, zero_from_experiments)
                print(f"  calibrated {variant.name}: {calibrations[variant.name].describe()}",
                      flush=True)
            calibration = calibrations[variant.name]
            for script in scripts:
                for row in (measure(variant, script, "uncal", shipped),
                            measure(variant, script, "cal",
                                    with_keys(calibration.control, settings),
                                    calibration.arm)):
                    rows.append(row)
                    print(row.line(), flush=True)
    for law in ("uncal", "cal"):
        mine = [row for row in rows if row.law == law]
        if not mine:
            continue
        good = sum(row.tip_rms <= CALIBRATED_TIP_RMS for row in mine)
        print(f"{law}: tip RMS <= {CALIBRATED_TIP_RMS} rad on {good} of {len(mine)} runs, "
              f"mean tip RMS {sum(row.tip_rms for row in mine) / len(mine):.4f} rad, "
              f"every target met on {sum(row.meets() for row in mine)}")
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", nargs="*", help="plant names (default: all)")
    parser.add_argument("--scripts", nargs="*", choices=sorted(SCRIPTS),
                        help="jog scripts (default: all)")
    parser.add_argument("--sampled", type=int, default=3,
                        help="plants drawn from the family's box besides its corners")
    parser.add_argument("--laws", nargs="*", choices=["before", "after"],
                        default=["before", "after"])
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="control.yaml keys changed for the after law (ablations), "
                        "e.g. presliding_gain_enabled=false")
    parser.add_argument("--cost-only", action="store_true",
                        help="only the per-update cost of each law")
    parser.add_argument("--seed", type=int, default=14, help="seed of the sampled plants")
    parser.add_argument("--calibrated", action="store_true",
                        help="per plant: calibrate it as `wirearm calibrate --lockstep` does, "
                        "then the shipped law with shipped (uncal) and calibrated (cal) configs")
    parser.add_argument("--zero-from-experiments", action="store_true",
                        help="with --calibrated: the zero pose read in the experiments' start-up "
                        "(input configs) instead of after one with the calibrated configs")
    args = parser.parse_args(list(argv) if argv is not None else [])
    after = with_keys(load_control_config(default_config_path("control.yaml")), args.set)
    chosen = [p for p in plants(args.sampled, args.seed)
              if not args.plants or p.name in args.plants]
    scripts = args.scripts or sorted(SCRIPTS)
    if args.calibrated:
        print(f"tip tracking, lock-step {DURATION_S:g} s per run, shipped law; uncal: shipped "
              f"configs, cal: `wirearm calibrate --lockstep` configs (zero pose: the simulated "
              f"protractor read to {PROTRACTOR_RESOLUTION_DEG} deg); target with calibration: "
              f"tip RMS <= {CALIBRATED_TIP_RMS} rad")
        for variant in chosen:
            print(f"  {variant.name}: {variant.describe()}")
        print(HEADER)
        run_calibrated(chosen, scripts, after, args.set, args.zero_from_experiments)
        return 0
    laws = {"before": before_law(after), "after": after}
    inputs = recorded_inputs(after)
    print(f"control-law update, TRACK cycles of a 6 s closed-loop run replayed "
          f"({sum(v.mode is Mode.TRACK for v in inputs)} cycles), us:")
    for law in ("before", "after"):
        median, p99 = update_cost_us(laws[law], inputs)
        print(f"  {law:<6} median {median:6.1f}  p99 {p99:6.1f}")
    if args.cost_only:
        return 0
    print(f"tip tracking, lock-step {DURATION_S:g} s per run, shipped uncalibrated configs; "
          f"targets: tip RMS <= {LIMITS['tip_rms']} rad, max <= {LIMITS['tip_max']} rad, "
          f"tension RMS <= {LIMITS['tension_rms']} N, chatter <= {LIMITS['chatter']} N")
    for variant in chosen:
        print(f"  {variant.name}: {variant.describe()}")
    print(HEADER)
    rows: list[Row] = []
    for variant in chosen:
        for script in scripts:
            for law in args.laws:
                row = measure(variant, script, law, laws[law])
                rows.append(row)
                print(row.line(), flush=True)
    for law in args.laws:
        mine = [row for row in rows if row.law == law]
        print(f"{law}: {sum(row.meets() for row in mine)} of {len(mine)} runs meet every target")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
