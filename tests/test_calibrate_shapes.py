"""`wirearm calibrate --from-shapes`: the CSV's errors name row and column; the fit recovers
known parameters; the paper's shipped Exp. 1 data gives its d back."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from controller.calibration.shapes import ShapesCsvError, fit_shapes, predict, read_shapes_csv
from controller.config import load_arm_config
from controller.statics import TipLoad
from firmware_host.cli import main
from firmware_host.commands.calibrate_shapes import PAPER_SHAPES_CSV, paper_shapes_fit
from tests.loop_support import ARM

HEADER = "case,t1_n,t2_n,fey_n,tip_x_m,tip_y_m,tip_angle_rad,dl_upper_m,dl_lower_m"


@pytest.mark.parametrize(("text", "message"), [
    ("t1_n,tip_x_m\n2,0.1\n", "missing column 't2_n'"),
    ("t1_n,t2_n,tip_x_m\n2,2,0.1\n3,abc,0.1\n", "line 3, column 't2_n': 'abc' is not a number"),
    ("t1_n,t2_n,tip_x_m\n2,2,12.0\n", "line 2, column 'tip_x_m': 12.0 is out of range"),
    ("t1_n,t2_n,tip_x_m\n2,-1,0.1\n", "line 2, column 't2_n': -1 is out of range"),
    ("t1_n,t2_n,weight\n2,2,1\n", "column 'weight': unknown column"),
    ("# note\nt1_n,t2_n,tip_x_m\n2,2\n", "line 3: 2 cells, the header has 3"),
    ("t1_n,t2_n,tip_x_m\n2,2,\n", "line 2: no measured column filled"),
])
def test_csv_errors_name_the_line_and_the_column(text: str, message: str) -> None:
    with pytest.raises(ShapesCsvError, match=message.replace("(", r"\(")):
        read_shapes_csv(text, ARM.link_count)


def _synthetic_csv(arm_truth) -> str:
    lines = [HEADER]
    for index, (t1, t2, fey) in enumerate([(2, 2, 0), (4, 2, 0), (6, 2, 0), (2, 4, 0),
                                           (6, 2, -0.1), (2, 5, -0.1)]):
        from controller.calibration.shapes import ShapeRow

        row = ShapeRow(0, "", (t1, t2), TipLoad(0.0, fey, 0.0),
                       dict.fromkeys(("tip_x_m", "tip_y_m", "tip_angle_rad", "dl_upper_m",
                                      "dl_lower_m"), 0.0))
        values, _ = predict(arm_truth, [row])
        lines.append(f"{index},{t1},{t2},{fey}," + ",".join(f"{v:.12g}" for v in values))
    return "\n".join(lines) + "\n"


def test_shapes_fit_recovers_known_parameters_from_noise_free_rows() -> None:
    truth = dataclasses.replace(ARM, joint_stiffness_nm_per_rad=0.11, wire_spacing_m=0.0102,
                                vertebra_mass_kg=0.0031, base_angle_rad=0.05)
    rows = read_shapes_csv(_synthetic_csv(truth), ARM.link_count)
    fit = fit_shapes(ARM, rows)
    assert fit.converged and fit.residual_rms_after < 1e-4 < fit.residual_rms_before
    for name in ("joint_stiffness_nm_per_rad", "wire_spacing_m", "vertebra_mass_kg"):
        assert fit.values[name]["value"] == pytest.approx(
            getattr(truth, name), rel=1e-4), name
    assert fit.values["base_angle_rad"]["value"] == pytest.approx(0.05, abs=1e-5)


def test_the_papers_exp1_rows_give_the_model_notes_spacing() -> None:
    fit = paper_shapes_fit(ARM)
    spacing = fit.values["wire_spacing_m"]
    assert float(spacing["value"]) == pytest.approx(0.01076, abs=2 * float(spacing["std"]))
    assert fit.residual_rms_after <= fit.residual_rms_before


def test_from_shapes_writes_a_loadable_arm_and_refuses_what_it_cannot_identify(
        tmp_path: Path, capsys) -> None:
    out = tmp_path / "shapes"
    assert main(["calibrate", "--from-shapes", str(PAPER_SHAPES_CSV), "--no-stops", "--fit",
                 "wire_spacing_m,vertebra_mass_kg", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["written"] and summary["out_dir"] == str(out)
    load_arm_config(out / "arm.yaml")
    refused = tmp_path / "refused"
    assert main(["calibrate", "--from-shapes", str(PAPER_SHAPES_CSV), "--no-stops", "--fit",
                 "joint_stiffness_nm_per_rad,wire_spacing_m,vertebra_mass_kg", "--out",
                 str(refused)]) == 2
    assert "joint_stiffness_nm_per_rad" in capsys.readouterr().err
    assert not refused.exists()
