"""`wirearm shape` and `wirearm solve`: JSON contracts and one-line errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from firmware_host.cli import main


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # exactly one JSON object
    data: dict[str, object] = json.loads(out)
    return data


def test_shape_json_contract(capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["shape", "--t1", "12", "--t2", "2", "--fey", "-1", "--json"])
    for key in ("theta_rad", "alpha_rad", "tip", "wire_length_change_m", "at_stop"):
        assert key in data
    theta = data["theta_rad"]
    assert isinstance(theta, list) and len(theta) == 9
    at_stop = data["at_stop"]
    assert isinstance(at_stop, list) and at_stop[0] is True and at_stop[-1] is True
    tip = data["tip"]
    assert isinstance(tip, dict) and set(tip) == {"x_m", "y_m", "angle_rad"}
    assert tip["angle_rad"] == pytest.approx(sum(theta))


def test_shape_no_stops_matches_paper_case4(capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["shape", "--t1", "8", "--t2", "2", "--no-stops", "--json"])
    lower, upper = data["wire_length_change_m"][1], data["wire_length_change_m"][0]  # type: ignore[index]
    # Paper Eq. 2 labelling: its dL1 is our lower wire.
    assert 1e3 * lower == pytest.approx(14.57, abs=0.5)
    assert 1e3 * upper == pytest.approx(-15.32, abs=0.5)


def test_solve_json_contract_round_trips_through_shape(capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["solve", "--tip-angle-deg", "50", "--fey", "-0.1", "--json"])
    for key in ("tension_n", "reachable", "theta_rad", "tip", "wire_length_change_m",
                "pulley_angle_rad"):
        assert key in data
    assert data["reachable"] is True
    tension = data["tension_n"]
    assert isinstance(tension, list)
    t1, t2 = float(tension[0]), float(tension[1])
    back = _json(capsys, ["shape", "--t1", repr(t1), "--t2", repr(t2), "--fey", "-0.1", "--json"])
    assert back["tip"]["angle_rad"] == pytest.approx(math.radians(50), abs=1e-6)  # type: ignore[index]


def test_solve_unreachable_exits_nonzero_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solve", "--tip-angle-deg", "170", "--json"]) == 3
    captured = capsys.readouterr()
    assert json.loads(captured.out)["reachable"] is False
    assert captured.err.count("\n") == 1 and "not reachable" in captured.err


@pytest.mark.parametrize("argv", [
    ["shape", "--t1", "-3", "--t2", "2"],
    ["shape", "--t1", "1", "--t2", "2", "--config", "/no/such/arm.yaml"],
    ["solve", "--tip-angle-deg", "10", "--pretension", "50"],
])
def test_bad_input_gives_one_error_line(capsys: pytest.CaptureFixture[str],
                                        argv: list[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


def test_non_numbers_are_rejected_by_the_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as caught:
        main(["shape", "--t1", "nan", "--t2", "2"])
    assert caught.value.code == 2
    assert "must be finite" in capsys.readouterr().err


def test_shape_plot_writes_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "shape.png"
    assert main(["shape", "--t1", "8", "--t2", "2", "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
    assert "tip:" in capsys.readouterr().out
