"""The real-time demo (the README's `make demo`): plant in its own process, controller here.

One short run through the CLI, shared by the tests that read it. A loaded CI host must not make
it flaky, and it must not hide a broken loop either: the test first measures this machine's
bare timer loop (the same `DeadlineSchedule` + `RealClock` as the executive's loop, doing no
work) for one second. If that loop alone misses more than BARE_MISS_LIMIT of its deadlines,
the machine cannot run any real-time loop at that moment, so a real-time result would say
nothing about the code: the test skips and prints the measured share. Otherwise the run must
reach RUN and end in RUN; one retry is allowed, because a 2-core host can still be stalled for
longer than the loop's 20-cycle overrun streak at any moment, and a second such stall in a row
is not the machine's noise but the loop's problem.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from pathlib import Path

import pytest

from firmware_host.apps.demo import DemoResult, realtime_verdict
from firmware_host.apps.demo_realtime import PlantReport, WorldClock
from firmware_host.cli import main
from firmware_host.core.timing import CycleTiming, DeadlineSchedule, RealClock

BARE_MISS_LIMIT = 0.05
PERIOD_S = 0.002
REALTIME_KEYS = {
    "lateness_median_us", "lateness_p99_us", "lateness_max_us", "compute_median_us",
    "compute_p99_us", "compute_max_us", "process_stalls", "process_stall_total_ms",
    "process_stall_max_ms", "plant_ticks", "plant_missed_ticks", "plant_tick_median_us",
    "plant_tick_p99_us", "realtime_verdict",
}


def _bare_miss_share(seconds: float = 1.0) -> float:
    schedule = DeadlineSchedule(RealClock(), PERIOD_S)
    cycles = round(seconds / PERIOD_S)
    while schedule.timing.cycles < cycles:
        schedule.wait_next()
    return schedule.timing.missed_deadlines / cycles


def _realtime_demo(out_dir: Path) -> dict[str, object]:
    argv = ["demo", "--json", "--no-plot", "--duration", "4", "--out", str(out_dir)]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(argv) == 0
    summary: dict[str, object] = json.loads(stdout.getvalue())
    return summary


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    share = _bare_miss_share()
    if share > BARE_MISS_LIMIT:
        pytest.skip(f"this machine's bare 2 ms timer loop missed {100 * share:.1f} % of its "
                    f"deadlines just now (limit {100 * BARE_MISS_LIMIT:g} %): too busy to "
                    "judge a real-time run")
    summary = _realtime_demo(tmp_path_factory.mktemp("rt"))
    if summary["final_state"] != "RUN":
        print(f"first real-time run ended in {summary['final_state']} "
              f"({summary['fault_reason']}): {summary['realtime_verdict']}; retrying once")
        summary = _realtime_demo(tmp_path_factory.mktemp("rt-retry"))
    return summary


@pytest.mark.slow
@pytest.mark.realtime
def test_realtime_demo_reaches_run_and_ends_in_run(realtime_run: dict[str, object]) -> None:
    summary = realtime_run
    assert summary["mode"] == "realtime"
    assert summary["final_state"] == "RUN", summary["realtime_verdict"]
    run_cycles, cycles = summary["run_cycles"], summary["cycles"]
    assert isinstance(run_cycles, int) and isinstance(cycles, int)
    assert 0 < run_cycles < cycles  # pretension first, then RUN to the end
    # The plant ran in its own process and fed the controller the whole time.
    plant_ticks = summary["plant_ticks"]
    assert isinstance(plant_ticks, int) and plant_ticks > 0
    rms = summary["tension_rms_error_n"]
    assert isinstance(rms, list) and all(isinstance(v, float) and v < 0.5 for v in rms)


@pytest.mark.slow
@pytest.mark.realtime
def test_realtime_demo_json_has_the_timing_keys(realtime_run: dict[str, object]) -> None:
    assert set(realtime_run) >= REALTIME_KEYS, REALTIME_KEYS - set(realtime_run)
    assert isinstance(realtime_run["realtime_verdict"], str)


def _result(missed: int, cycles: int, plant_missed: int = 0,
            stalls: tuple[int, float, float] = (0, 0.0, 0.0)) -> DemoResult:
    timing = CycleTiming(PERIOD_S, cycles=cycles, missed_deadlines=missed)
    timing.lateness_s.extend([0.0] * cycles)
    return DemoResult(timing=timing, stalls=stalls,
                      plant=PlantReport(ticks=2 * cycles - plant_missed,
                                        missed_ticks=plant_missed, tick_median_us=400.0))


def test_verdict_says_a_run_kept_real_time() -> None:
    summary = {"cycles": 1000, "final_state": "RUN", "fault_reason": None, "duration_s": 2.0}
    text = realtime_verdict(_result(missed=2, cycles=1000), summary)
    assert text.startswith("kept real time") and "RUN" in text


def test_verdict_blames_the_machine_for_a_timing_fault_and_names_lockstep() -> None:
    summary = {"cycles": 1000, "final_state": "FAULT", "fault_reason": "OVERRUN_STREAK",
               "duration_s": 2.0}
    text = realtime_verdict(_result(missed=300, cycles=1000), summary)
    assert text.startswith("this machine did not keep real time")
    assert "missed 300 of 1300 deadlines" in text and "2 ms period" in text
    assert "follows from that" in text and "--lockstep" in text


def test_verdict_does_not_blame_the_machine_for_a_fault_of_the_arm() -> None:
    summary = {"cycles": 1000, "final_state": "FAULT", "fault_reason": "SLACK_WIRE",
               "duration_s": 2.0}
    text = realtime_verdict(_result(missed=300, cycles=1000), summary)
    assert "follows from that" not in text


def test_verdict_reports_a_plant_that_fell_far_behind_and_notes_stalls() -> None:
    summary = {"cycles": 1000, "final_state": "RUN", "fault_reason": None, "duration_s": 2.0}
    behind = realtime_verdict(_result(missed=0, cycles=1000, plant_missed=1500), summary)
    assert behind.startswith("this machine did not keep real time") and "plant held" in behind
    noted = realtime_verdict(_result(missed=0, cycles=1000, plant_missed=10,
                                     stalls=(1, 0.05, 0.05)), summary)
    assert noted.startswith("kept real time") and "stopped both processes 1 time" in noted


def test_world_clock_freezes_a_gap_nobody_read_through_and_not_the_start() -> None:
    clock = WorldClock(max_gap_s=0.02)
    clock.start_at(time.monotonic() + 0.03)
    clock.sleep_until(0.0)  # waiting for the zero is no stall
    assert clock.stalls[0] == 0
    before = clock.now()
    time.sleep(0.06)  # nobody reads the clock: the whole "machine" stood still
    after = clock.now()
    count, frozen_s, longest_s = clock.stalls
    assert count == 1 and frozen_s >= 0.06 and longest_s == frozen_s
    assert abs(after - before) < 1e-6  # the world saw no time pass
