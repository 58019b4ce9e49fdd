"""`wirearm plot LOG`: tensions, pulley angles, tip angle vs simulated truth, lateness."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from firmware_host.core.telemetry import read_telemetry


def read_any_telemetry(log_path: str | Path) -> dict[str, list[float]]:
    """The columns of a telemetry CSV, or of the per-cycle channel of a telemetry MCAP."""
    if Path(log_path).suffix.lower() == ".mcap":
        from firmware_host.apps.foxglove.mcap_log import read_mcap_telemetry

        return read_mcap_telemetry(log_path)
    return read_telemetry(log_path)


def plot_telemetry(log_path: str | Path, png_path: str | Path) -> Path:
    """Draw a telemetry CSV or MCAP to a four-panel PNG and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = {k: np.asarray(v) for k, v in read_any_telemetry(log_path).items()}
    time_s = data["time_s"]
    figure, axes = plt.subplots(2, 2, figsize=(12, 8))
    tension, pulley, tip, lateness = axes.ravel()
    for wire, color in ((1, "tab:blue"), (2, "tab:orange")):
        tension.plot(time_s, data[f"measured_tension{wire}_n"], color=color, lw=0.8,
                     label=f"measured T{wire}")
        tension.plot(time_s, data[f"desired_tension{wire}_n"], color=color, ls="--", lw=1.2,
                     label=f"desired T{wire}")
        pulley.plot(time_s, np.degrees(data[f"pulley_position{wire}_rad"]), color=color, lw=0.8,
                    label=f"motor {wire} measured")
        pulley.plot(time_s, np.degrees(data[f"pulley_command{wire}_rad"]), color=color, ls="--",
                    lw=1.2, label=f"motor {wire} command")
    tension.set(xlabel="time (s)", ylabel="tension (N)", title="Wire tensions")
    pulley.set(xlabel="time (s)", ylabel="pulley angle (deg)", title="Pulley angles")
    tip.plot(time_s, np.degrees(data["target_tip_angle_rad"]), "k--", label="target")
    tip.plot(time_s, np.degrees(data["model_tip_angle_rad"]), color="tab:green", lw=0.8,
             label="model (feedforward)")
    # Logs written before the column existed have no estimate.
    estimate = data.get("estimated_tip_angle_rad")
    if estimate is not None and np.any(np.isfinite(estimate)):
        tip.plot(time_s, np.degrees(estimate), color="tab:purple", lw=0.8,
                 label="estimate (wire kinematics)")
    if np.any(np.isfinite(data["truth_tip_angle_rad"])):
        tip.plot(time_s, np.degrees(data["truth_tip_angle_rad"]), color="tab:red",
                 label="simulated truth")
    tip.set(xlabel="time (s)", ylabel="tip angle (deg)", title="Tip angle")
    late_us = 1e6 * data["lateness_s"]
    late_us = late_us[np.isfinite(late_us)]
    if late_us.size and np.any(late_us > 0):
        lateness.hist(late_us, bins=60, log=True, color="tab:gray")
        p99 = float(np.percentile(late_us, 99))
        lateness.axvline(p99, color="tab:red", ls="--", label=f"p99 {p99:.0f} us")
    else:
        # A lock-step run keeps simulated time: every cycle is on time by construction.
        lateness.text(0.5, 0.5, "no cycle was late\n(a lock-step run has no wall clock)",
                      ha="center", va="center", transform=lateness.transAxes, color="tab:gray")
    lateness.set(xlabel="lateness (us)", ylabel="cycles", title=_lateness_title(data))
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    figure.tight_layout()
    out = Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    plt.close(figure)
    return out


def _lateness_title(data: dict[str, np.ndarray]) -> str:
    missed = data["missed_deadlines"]
    total = int(missed[-1]) if missed.size and math.isfinite(missed[-1]) else 0
    return f"Cycle lateness ({total} missed deadlines)"
