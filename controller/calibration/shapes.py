"""Offline calibration from measured backbone shapes (`wirearm calibrate --from-shapes`).

A shapes CSV has a header and one row per load case. Columns (SI units; an empty cell is
"not measured"; lines starting with # are comments):
- t1_n, t2_n (required): wire tensions as the arm feels them;
- fex_n, fey_n, me_nm (optional, default 0): the tip load;
- measurements, any subset per row: theta1_rad .. thetaN_rad (joint angles), tip_x_m,
  tip_y_m, tip_angle_rad (tip pose), dl_upper_m, dl_lower_m (in-arm wire length changes,
  physical labelling: upper = wire 1);
- case (optional): a label, not used by the fit.
The fit adjusts joint stiffness, wire spacing, vertebra mass and base angle (or the subset
asked for) by least squares on the forward statics, each measurement kind divided by its
typical noise (`NOISE`), and reports each value with its std (covariance times the reduced
chi-square) and the residuals before and after.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from controller.config import ArmConfig
from controller.errors import ControllerError
from controller.forward import forward_statics
from controller.kinematics import FloatArray, tip_pose, wire_length_change_m
from controller.statics import StaticsModel, TipLoad

NOISE = {"theta": 0.005, "tip_x_m": 0.0005, "tip_y_m": 0.0005, "tip_angle_rad": 0.005,
         "dl_upper_m": 5e-5, "dl_lower_m": 5e-5}
LIMITS = {"t1_n": (0.0, 1000.0), "t2_n": (0.0, 1000.0), "fex_n": (-1000.0, 1000.0),
          "fey_n": (-1000.0, 1000.0), "me_nm": (-100.0, 100.0), "tip_x_m": (-10.0, 10.0),
          "tip_y_m": (-10.0, 10.0), "tip_angle_rad": (-7.0, 7.0),
          "dl_upper_m": (-1.0, 1.0), "dl_lower_m": (-1.0, 1.0)}
THETA_LIMIT_RAD = math.pi
SHAPE_PARAMETERS = {  # name: (unit, log-scaled)
    "joint_stiffness_nm_per_rad": ("N*m/rad", True),
    "wire_spacing_m": ("m", True),
    "vertebra_mass_kg": ("kg", True),
    "base_angle_rad": ("rad", False),
}


class ShapesCsvError(ControllerError, ValueError):
    """A shapes CSV that cannot be used; the message names the row (file line) and column."""


@dataclass(frozen=True)
class ShapeRow:
    line: int
    case: str
    tension_n: tuple[float, float]
    load: TipLoad
    measured: dict[str, float]  # column -> value (theta columns as theta1_rad ...)


@dataclass(frozen=True)
class ShapesFit:
    values: dict[str, dict[str, float | str]]
    residual_rms_before: float  # in units of the noise (dimensionless, 1 = at the noise)
    residual_rms_after: float
    residual_before: FloatArray  # per measurement, in its own unit
    residual_after: FloatArray
    labels: list[str]  # "line:column" per measurement
    converged: bool
    arm: ArmConfig


def read_shapes_csv(text: str, link_count: int, source: str = "shapes CSV") -> list[ShapeRow]:
    """Parse and check a shapes CSV (see module doc); raises ShapesCsvError."""
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise ShapesCsvError(f"{source}: no header and no rows")
    reader = csv.reader(io.StringIO("\n".join(line for _, line in lines)))
    rows = list(reader)
    header = [name.strip() for name in rows[0]]
    theta_columns = [f"theta{i}_rad" for i in range(1, link_count + 1)]
    known = {"case", "t1_n", "t2_n", "fex_n", "fey_n", "me_nm", *theta_columns,
             *(k for k in NOISE if k != "theta")}
    header_line = lines[0][0]
    for name in header:
        if name not in known:
            raise ShapesCsvError(f"{source}: line {header_line}, column {name!r}: unknown "
                                 f"column; known: {', '.join(sorted(known))}")
    for required in ("t1_n", "t2_n"):
        if required not in header:
            raise ShapesCsvError(f"{source}: line {header_line}: missing column {required!r}")
    result = []
    for (number, _), cells in zip(lines[1:], rows[1:], strict=True):
        if len(cells) != len(header):
            raise ShapesCsvError(f"{source}: line {number}: {len(cells)} cells, the header "
                                 f"has {len(header)}")
        values: dict[str, float] = {}
        case = ""
        for name, raw in zip(header, cells, strict=True):
            cell = raw.strip()
            if name == "case":
                case = cell
                continue
            if not cell:
                if name in ("t1_n", "t2_n"):
                    raise ShapesCsvError(f"{source}: line {number}, column {name!r}: empty; "
                                         "the tensions are required")
                continue
            values[name] = _number(source, number, name, cell)
        measured = {k: v for k, v in values.items()
                    if k not in ("t1_n", "t2_n", "fex_n", "fey_n", "me_nm")}
        if not measured:
            raise ShapesCsvError(f"{source}: line {number}: no measured column filled")
        load = TipLoad(values.get("fex_n", 0.0), values.get("fey_n", 0.0),
                       values.get("me_nm", 0.0))
        result.append(ShapeRow(number, case, (values["t1_n"], values["t2_n"]), load, measured))
    if not result:
        raise ShapesCsvError(f"{source}: a header but no rows")
    return result


def _number(source: str, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise ShapesCsvError(f"{source}: line {line}, column {column!r}: {cell!r} is not a "
                             "number") from None
    low, high = LIMITS.get(column, (-THETA_LIMIT_RAD, THETA_LIMIT_RAD))
    if not (math.isfinite(value) and low <= value <= high):
        raise ShapesCsvError(f"{source}: line {line}, column {column!r}: {cell} is out of "
                             f"range [{low:g}, {high:g}] (SI units: N, m, rad)")
    return value


def _start(arm: ArmConfig, name: str) -> float:
    """The fitted coordinate of `name` in `arm` (log for the positive parameters)."""
    if name not in SHAPE_PARAMETERS:
        raise ValueError(f"cannot fit {name!r}; choose from {', '.join(SHAPE_PARAMETERS)}")
    value = arm.joint_stiffness if name == "joint_stiffness_nm_per_rad" else getattr(arm, name)
    return math.log(max(float(value), 1e-9)) if SHAPE_PARAMETERS[name][1] else float(value)


def _arm_for(arm: ArmConfig, names: Sequence[str], x: FloatArray) -> ArmConfig:
    changes: dict[str, float] = {"joint_stiffness_nm_per_rad": arm.joint_stiffness}
    for name, value in zip(names, x, strict=True):
        changes[name] = math.exp(value) if SHAPE_PARAMETERS[name][1] else float(value)
    return dataclasses.replace(arm, **changes)  # type: ignore[arg-type]


def predict(arm: ArmConfig, rows: Sequence[ShapeRow]) -> tuple[FloatArray, list[str]]:
    """Every measured quantity of every row as the model with `arm` predicts it."""
    model = StaticsModel(arm)
    values, labels = [], []
    for row in rows:
        solution = forward_statics(model, row.tension_n, row.load)
        theta = solution.theta_rad
        tip = tip_pose(theta, arm)
        change = wire_length_change_m(theta, arm)
        for name in row.measured:
            if name.startswith("theta"):
                values.append(float(theta[int(name[5:-4]) - 1]))
            else:
                values.append({"tip_x_m": tip.x_m, "tip_y_m": tip.y_m,
                               "tip_angle_rad": tip.angle_rad, "dl_upper_m": float(change[0]),
                               "dl_lower_m": float(change[1])}[name])
            labels.append(f"{row.line}:{name}")
    return np.array(values), labels


def fit_shapes(arm: ArmConfig, rows: Sequence[ShapeRow],
               names: Sequence[str] = tuple(SHAPE_PARAMETERS)) -> ShapesFit:
    """Least-squares fit of `names` to the rows; values carry their std (see module doc)."""
    measured = np.array([v for row in rows for v in row.measured.values()])
    noise = np.array([NOISE["theta" if k.startswith("theta") else k]
                      for row in rows for k in row.measured])
    start = np.array([_start(arm, name) for name in names])

    def residual(x: FloatArray) -> FloatArray:
        predicted, _ = predict(_arm_for(arm, names, x), rows)
        weighted: FloatArray = (predicted - measured) / noise
        return weighted

    before_pred, labels = predict(arm, rows)
    solution = least_squares(residual, start, method="lm", x_scale="jac")
    jacobian = solution.jac
    dof = max(measured.size - len(names), 1)
    chi2 = float(solution.fun @ solution.fun) / dof
    covariance = np.linalg.pinv(jacobian.T @ jacobian) * max(chi2, 1.0)
    if measured.size <= len(names):
        covariance[:] = np.inf  # no redundancy: no uncertainty can be estimated
    std = np.sqrt(np.abs(np.diag(covariance)))
    fitted_arm = _arm_for(arm, names, solution.x)
    after_pred, _ = predict(fitted_arm, rows)
    values: dict[str, dict[str, float | str]] = {}
    for index, name in enumerate(names):
        unit, logged = SHAPE_PARAMETERS[name]
        value = math.exp(solution.x[index]) if logged else float(solution.x[index])
        values[name] = {"value": value, "unit": unit,
                        "std": value * float(std[index]) if logged else float(std[index])}
    return ShapesFit(values, _rms((before_pred - measured) / noise),
                     _rms((after_pred - measured) / noise), before_pred - measured,
                     after_pred - measured, labels, bool(solution.success), fitted_arm)


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(values**2)))
