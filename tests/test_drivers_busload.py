"""Bus-load figures quoted in docs/bus.md."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.busload import bus_load, classic_frame_bits

DOC = Path(__file__).resolve().parent.parent / "docs" / "bus.md"


@pytest.mark.parametrize(("dlc", "worst", "nominal"), [(0, 55, 47), (4, 95, 79), (6, 115, 95),
                                                       (8, 135, 111)])
def test_classic_frame_bits(dlc, worst, nominal):
    assert classic_frame_bits(dlc) == worst
    assert classic_frame_bits(dlc, worst_case_stuffing=False) == nominal


@pytest.mark.parametrize(("rate_hz", "frames", "percent"), [(250, 1560, 19.85), (500, 3060, 39.1),
                                                            (1000, 6060, 77.6)])
def test_bus_load_matches_the_documented_table(rate_hz, frames, percent):
    load = bus_load(rate_hz)
    assert load.frames_per_s == frames
    assert load.percent_of_bitrate == pytest.approx(percent)
    assert f"{load.percent_of_bitrate:.1f} %" in DOC.read_text(encoding="utf-8")


def test_dlc_beyond_classic_can_is_refused():
    with pytest.raises(ValueError, match=r"0\.\.8"):
        classic_frame_bits(9)
