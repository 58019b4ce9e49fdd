"""`wirearm paper`: figures are written and the Exp. 1 table reproduces cases 1, 3 and 4."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from firmware_host.cli import main

EXPECTED_FIGURES = (
    "fig5_exp1_backbone.png",
    "fig6_exp1_rotations.png",
    "fig7_exp2_backbone.png",
    "fig8_exp2_rotations.png",
    "fig9_pretension.png",
    "fig10_load_cases.png",
)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_paper_writes_figures_and_reproduces_cases_1_3_4(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["paper", "--out", str(tmp_path), "--json"])
    assert status == 0
    document = json.loads(capsys.readouterr().out)

    for name in EXPECTED_FIGURES:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        # An empty axes saves to a few kB; curves, markers and a legend take far more.
        assert len(data) > 20_000, (name, len(data))
    assert sorted(Path(p).name for p in document["figures"]) == sorted(EXPECTED_FIGURES)

    assert document["stops_enforced"] is False
    assert document["labelling"] == "paper_eq2"
    rows = document["rows"]
    at_paper_tension = {row["case"]: row for row in rows
                        if row["model_t1_n"] == row["paper_t1_n"]}
    assert sorted(at_paper_tension) == [1, 2, 3, 4]
    for case in (1, 3, 4):
        row = at_paper_tension[case]
        assert row["reproducible"] is True
        assert max(abs(r) for r in row["residual_mm"]) < 0.5, row
        assert row["within_tolerance"] is True

    # Case 2 is reported honestly: off by millimetres at 6 N, matched at 4.5 N.
    assert at_paper_tension[2]["reproducible"] is False
    assert at_paper_tension[2]["max_abs_residual_mm"] > 2.0
    effective = [row for row in rows if row["case"] == 2 and row["model_t1_n"] == 4.5]
    assert len(effective) == 1
    assert effective[0]["max_abs_residual_mm"] < 0.5


@pytest.mark.slow
def test_paper_text_table_names_the_unreproducible_case(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["paper", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "Cases 1, 3, 4 reproduce the paper within 0.5 mm" in text
    assert "not reproducible" in text


def test_paper_missing_config_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["paper", "--out", str(tmp_path), "--config", str(tmp_path / "nope.yaml")])
    assert status != 0
    error = capsys.readouterr().err.strip()
    assert error.startswith("wirearm paper: error:")
    assert "\n" not in error
