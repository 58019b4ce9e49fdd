"""The paper's experiments computed with our model, and their figures (Figs. 5-10) as PNGs.

Pure computation (`exp1_shapes`, `exp1_length_table`, ...) is kept apart from drawing so the
table can be checked without matplotlib. Figures are drawn on `matplotlib.figure.Figure`
objects with the Agg canvas directly: no pyplot, so no global backend or figure registry is
touched (the command may run inside a test process or a GUI session).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from controller.config import ArmConfig
from controller.forward import ForwardSolution, forward_statics
from controller.kinematics import FloatArray, joint_positions_m, paper_eq2_length_change_m
from controller.statics import NO_LOAD, StaticsModel, TipLoad

# Paper Exp. 1 (Sec. V.A): T1 with T2 = 2 N, no load, and the reported (dL1, dL2) in mm in the
# paper's Eq. 2 labelling (its dL1 is our lower wire).
EXP1_T2_N = 2.0
EXP1_CASES: tuple[tuple[int, float, tuple[float, float]], ...] = (
    (1, 2.0, (-2.66, 2.62)),
    (2, 6.0, (3.24, -3.35)),
    (3, 7.0, (10.72, -11.19)),
    (4, 8.0, (14.57, -15.32)),
)
# Case 2's reported numbers are what T1 ~ 4.5 N gives; no consistent model gives them at 6 N.
EXP1_CASE2_EFFECTIVE_T1_N = 4.5
RESIDUAL_TOLERANCE_MM = 0.5
EXP2_LOAD = TipLoad(fey_n=-1.0)  # the paper's "Fey = 1 N" is a 1 N weight hung at the tip
EXP2_T1_N = (10.0, 11.0, 12.0)
EXP3_PRETENSION_N = (0.0, 1.0, 2.0, 3.0, 4.0)
FIG10_T_N = (8.0, 2.0)
FIG10_LOADS: tuple[TipLoad, ...] = (
    TipLoad(fex_n=0.5),
    TipLoad(fey_n=0.5),
    TipLoad(me_nm=0.05),
    TipLoad(fex_n=0.5, fey_n=-0.5),
    TipLoad(fex_n=0.5, fey_n=-0.5, me_nm=-0.05),
)
RAMP_STEP_N = 0.25
COLOURS = ("tab:red", "tab:green", "tab:blue", "tab:purple", "tab:orange")


@dataclass(frozen=True)
class LengthRow:
    """One row of the Exp. 1 wire length table (mm, paper's Eq. 2 labelling, no stops)."""

    case: int
    paper_t1_n: float
    model_t1_n: float
    t2_n: float
    paper_dl_mm: tuple[float, float]
    model_dl_mm: tuple[float, float]
    reproducible: bool
    note: str

    @property
    def residual_mm(self) -> tuple[float, float]:
        """Ours minus the paper's, mm."""
        return (self.model_dl_mm[0] - self.paper_dl_mm[0],
                self.model_dl_mm[1] - self.paper_dl_mm[1])

    @property
    def max_abs_residual_mm(self) -> float:
        return max(abs(r) for r in self.residual_mm)

    def as_dict(self) -> dict[str, object]:
        return {
            "case": self.case,
            "paper_t1_n": self.paper_t1_n,
            "model_t1_n": self.model_t1_n,
            "t2_n": self.t2_n,
            "paper_dl_mm": list(self.paper_dl_mm),
            "model_dl_mm": [round(v, 4) for v in self.model_dl_mm],
            "residual_mm": [round(v, 4) for v in self.residual_mm],
            "max_abs_residual_mm": round(self.max_abs_residual_mm, 4),
            "within_tolerance": self.max_abs_residual_mm < RESIDUAL_TOLERANCE_MM,
            "reproducible": self.reproducible,
            "note": self.note,
        }


def without_stops(arm: ArmConfig) -> ArmConfig:
    """The arm as the paper simulated it: joint stops not enforced."""
    return dataclasses.replace(arm, joint_stops_enabled=False)


def ramped_solution(
    model: StaticsModel, t1_n: float, t2_n: float, load: TipLoad = NO_LOAD
) -> ForwardSolution:
    """Equilibrium reached by raising T1 slowly from T2 with the load applied, as in the
    experiments: some loads are bistable and continuity picks the branch the arm is on."""
    theta = np.zeros(model.link_count)
    solution = forward_statics(model, (t2_n, t2_n), load, theta)
    steps = max(1, math.ceil(abs(t1_n - t2_n) / RAMP_STEP_N))
    for t1 in np.linspace(t2_n, t1_n, steps + 1)[1:]:
        solution = forward_statics(model, (float(t1), t2_n), load, solution.theta_rad)
    return solution


def exp1_length_table(arm: ArmConfig) -> list[LengthRow]:
    """Paper Exp. 1 wire length changes next to ours (no stops, Eq. 2 labelling), with case 2
    recomputed at the tension its numbers actually correspond to."""
    model = StaticsModel(without_stops(arm))
    rows: list[LengthRow] = []
    for case, t1_n, paper_mm in EXP1_CASES:
        solution = ramped_solution(model, t1_n, EXP1_T2_N)
        ours = paper_eq2_length_change_m(solution.theta_rad, model.arm) * 1e3
        reproducible = case != 2
        note = "" if reproducible else (
            "not reproducible by a consistent model at 6 N; "
            f"see the {EXP1_CASE2_EFFECTIVE_T1_N} N row")
        rows.append(LengthRow(case, t1_n, t1_n, EXP1_T2_N, paper_mm,
                              (float(ours[0]), float(ours[1])), reproducible, note))
        if case == 2:
            effective = ramped_solution(model, EXP1_CASE2_EFFECTIVE_T1_N, EXP1_T2_N)
            ours = paper_eq2_length_change_m(effective.theta_rad, model.arm) * 1e3
            rows.append(LengthRow(
                case, t1_n, EXP1_CASE2_EFFECTIVE_T1_N, EXP1_T2_N, paper_mm,
                (float(ours[0]), float(ours[1])), False,
                f"case 2's numbers match T1 = {EXP1_CASE2_EFFECTIVE_T1_N} N, not 6 N"))
    return rows


def format_length_table(rows: Sequence[LengthRow]) -> str:
    """Plain-text table of `exp1_length_table`."""
    lines = [
        "Exp. 1 wire length changes, paper's Eq. 2 labelling (dL1 = lower wire), stops off, mm",
        f"{'case':>4} {'T1 paper':>8} {'T1 ours':>7} {'dL1 paper':>9} {'dL1 ours':>8} "
        f"{'res':>6} {'dL2 paper':>9} {'dL2 ours':>8} {'res':>6}  verdict",
    ]
    for row in rows:
        residual = row.residual_mm
        if row.reproducible:
            verdict = ("ok" if row.max_abs_residual_mm < RESIDUAL_TOLERANCE_MM
                       else f"off by > {RESIDUAL_TOLERANCE_MM} mm")
        else:
            verdict = row.note
        lines.append(
            f"{row.case:>4} {row.paper_t1_n:>8.2f} {row.model_t1_n:>7.2f} "
            f"{row.paper_dl_mm[0]:>9.2f} {row.model_dl_mm[0]:>8.2f} {residual[0]:>+6.2f} "
            f"{row.paper_dl_mm[1]:>9.2f} {row.model_dl_mm[1]:>8.2f} {residual[1]:>+6.2f}  "
            f"{verdict}")
    return "\n".join(lines)


# -- figures ----------------------------------------------------------------------------------
def _new_figure(width_in: float = 8.0, height_in: float = 4.4) -> Figure:
    return Figure(figsize=(width_in, height_in), dpi=110, layout="constrained")


def _backbone(axes: Axes, theta: FloatArray, arm: ArmConfig, colour: str, label: str,
              style: str = "-") -> None:
    points = joint_positions_m(theta, arm.link_length_m, arm.base_angle_rad) * 1e3
    # Hollow markers tell the dashed variants apart in the legend.
    face = colour if style == "-" else "none"
    axes.plot(points[:, 0], points[:, 1], style, color=colour, marker="o", markerfacecolor=face,
              markersize=3.5, label=label)


def _finish_backbone(axes: Axes, title: str) -> None:
    axes.set_xlabel("x (mm)")
    axes.set_ylabel("y (mm)")
    axes.set_aspect("equal", adjustable="datalim")
    axes.grid(True, alpha=0.3)
    # Outside the axes: the curves fill the plot and a legend inside would hide some.
    axes.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    axes.set_title(title, fontsize=9)


def _rotations(axes: Axes, solutions: Sequence[tuple[FloatArray, str, str, str]],
               arm: ArmConfig, title: str) -> None:
    joints = np.arange(1, arm.link_count + 1)
    for theta, colour, label, style in solutions:
        axes.plot(joints, np.degrees(theta), style, color=colour, marker="o",
                  markersize=4, label=label)
    for limit in (-arm.joint_stop_deg, arm.joint_stop_deg):
        axes.axhline(limit, color="0.4", linestyle=":", linewidth=1)
    axes.set_xlabel("joint i")
    axes.set_ylabel("theta_i (deg)")
    axes.set_xticks(joints)
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=7)
    axes.set_title(title, fontsize=9)


def _save(figure: Figure, path: Path) -> Path:
    figure.savefig(path)
    return path


def write_figures(arm: ArmConfig, out_dir: Path) -> list[Path]:
    """Figs. 5-10 of the paper as PNGs in `out_dir` (created); returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    free_model = StaticsModel(without_stops(arm))
    stop_model = StaticsModel(dataclasses.replace(arm, joint_stops_enabled=True))
    paths: list[Path] = []

    # Figs. 5 and 6: Exp. 1, solid with stops, dashed without (as the paper simulated).
    exp1 = [(t1, ramped_solution(free_model, t1, EXP1_T2_N),
             ramped_solution(stop_model, t1, EXP1_T2_N)) for _, t1, _ in EXP1_CASES]
    figure = _new_figure()
    axes = figure.add_subplot()
    for (t1, free, stopped), colour in zip(exp1, COLOURS, strict=False):
        _backbone(axes, free.theta_rad, arm, colour, f"T1 = {t1:g} N, no stops", "--")
        _backbone(axes, stopped.theta_rad, arm, colour, f"T1 = {t1:g} N, stops")
    _finish_backbone(axes, "Fig. 5: Exp. 1 backbone, T2 = 2 N, no load")
    paths.append(_save(figure, out_dir / "fig5_exp1_backbone.png"))

    figure = _new_figure()
    axes = figure.add_subplot()
    curves = []
    for (t1, free, stopped), colour in zip(exp1, COLOURS, strict=False):
        curves.append((free.theta_rad, colour, f"T1 = {t1:g} N, no stops", "--"))
        curves.append((stopped.theta_rad, colour, f"T1 = {t1:g} N, stops", "-"))
    _rotations(axes, curves, arm, "Fig. 6: Exp. 1 joint rotations (dotted: stops)")
    paths.append(_save(figure, out_dir / "fig6_exp1_rotations.png"))

    # Figs. 7 and 8: Exp. 2, a 1 N tip weight, stops enforced: the S shape.
    exp2 = [(t1, ramped_solution(stop_model, t1, EXP1_T2_N, EXP2_LOAD)) for t1 in EXP2_T1_N]
    figure = _new_figure()
    axes = figure.add_subplot()
    for (t1, solution), colour in zip(exp2, COLOURS, strict=False):
        _backbone(axes, solution.theta_rad, arm, colour, f"T1 = {t1:g} N")
    _finish_backbone(axes, "Fig. 7: Exp. 2 backbone, 1 N tip weight (Fey = -1 N), stops")
    paths.append(_save(figure, out_dir / "fig7_exp2_backbone.png"))

    figure = _new_figure()
    axes = figure.add_subplot()
    _rotations(axes, [(s.theta_rad, c, f"T1 = {t1:g} N", "-")
                      for (t1, s), c in zip(exp2, COLOURS, strict=False)],
               arm, "Fig. 8: Exp. 2 joint rotations, 1 N tip weight (dotted: stops)")
    paths.append(_save(figure, out_dir / "fig8_exp2_rotations.png"))

    # Fig. 9: equal pretensions; the ideal model is exactly independent of them, the chord
    # model softens slightly with T1 + T2.
    chord_model = StaticsModel(stop_model.arm, wire_model="chord")
    figure = _new_figure()
    axes = figure.add_subplot()
    ideal_model = StaticsModel(stop_model.arm, wire_model="ideal")
    for tension, colour in zip(EXP3_PRETENSION_N, COLOURS, strict=True):
        ideal = forward_statics(ideal_model, (tension, tension))
        chord = forward_statics(chord_model, (tension, tension))
        _backbone(axes, ideal.theta_rad, arm, colour, f"T1 = T2 = {tension:g} N, ideal")
        _backbone(axes, chord.theta_rad, arm, colour, f"T1 = T2 = {tension:g} N, chord", ":")
    _finish_backbone(axes, "Fig. 9: pretension independence (ideal curves coincide)")
    paths.append(_save(figure, out_dir / "fig9_pretension.png"))

    # Fig. 10: the five simulated loading cases of the paper's discussion.
    figure = _new_figure(9.5, 4.8)
    axes = figure.add_subplot()
    t1_n, t2_n = FIG10_T_N
    for index, (load, colour) in enumerate(zip(FIG10_LOADS, COLOURS, strict=True), start=1):
        label = (f"case {index}: Fex {load.fex_n:g}, Fey {load.fey_n:g} N, "
                 f"Me {load.me_nm:g} N*m")
        free = ramped_solution(free_model, t1_n, t2_n, load)
        stopped = ramped_solution(stop_model, t1_n, t2_n, load)
        _backbone(axes, free.theta_rad, arm, colour, label + ", no stops", "--")
        _backbone(axes, stopped.theta_rad, arm, colour, label + ", stops")
    _finish_backbone(axes, "Fig. 10: loading cases, T1 = 8 N, T2 = 2 N")
    paths.append(_save(figure, out_dir / "fig10_load_cases.png"))
    return paths
