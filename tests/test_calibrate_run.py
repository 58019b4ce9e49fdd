"""`wirearm calibrate --lockstep`: the experiments through the executive, the outputs, and
every abort path writing nothing."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from controller.config import load_arm_config
from controller.control_config import load_control_config
from controller.control_law import TensionController
from controller.experiment import ExperimentPlan, ProgramStatus
from firmware_host.apps.calibrate import (
    CalibrationAbortedError,
    run_lockstep,
    with_auto_run,
    zero_pose_after_startup,
)
from firmware_host.cli import main
from tests.conftest import REPO
from tests.loop_support import ARM, BUS, CONTROL, SIM

pytestmark = pytest.mark.slow  # whole calibration experiments in lock-step
SPREAD_OVER_WORKERS = True  # one calibration run per test, none shared (tests/conftest.py)

SIM_YAML = (REPO / "configs" / "sim.yaml").read_text(encoding="utf-8")
JSON_KEYS = {"parameters", "residual_rms", "experiments", "final_state", "out_dir"}


def _sim_with_fault(tmp_path: Path, fault: str) -> Path:
    path = tmp_path / "sim.yaml"
    path.write_text(SIM_YAML.replace("  faults: []", f'  faults: ["{fault}"]'), encoding="utf-8")
    return path


def test_a_fault_during_an_experiment_stops_it_and_writes_nothing(tmp_path: Path,
                                                                  capsys) -> None:
    out = tmp_path / "out"
    status = main(["calibrate", "--lockstep", "--sim-config",
                   str(_sim_with_fault(tmp_path, "motor-fault@2.2")), "--out", str(out),
                   "--json"])
    assert status == 1
    assert not out.exists()
    summary = json.loads(capsys.readouterr().out)
    assert summary.keys() >= JSON_KEYS
    assert summary["out_dir"] is None and not summary["written"]
    assert "DRIVE_FAULT" in summary["refused"]


def test_ctrl_c_stops_the_experiment_with_exit_code_130() -> None:
    def interrupt(status: ProgramStatus, simulated_s: float, wall_s: float) -> None:
        if simulated_s > 1.8:
            raise KeyboardInterrupt

    with pytest.raises(CalibrationAbortedError) as caught:
        run_lockstep(ARM, with_auto_run(CONTROL), BUS, SIM, ExperimentPlan(),
                     progress=interrupt)
    assert caught.value.exit_code == 130


def test_a_time_out_aborts() -> None:
    with pytest.raises(CalibrationAbortedError, match="time-out"):
        run_lockstep(ARM, with_auto_run(CONTROL), BUS, SIM, ExperimentPlan(), timeout_s=1.5)


def test_levels_outside_the_control_limits_are_refused_before_anything_moves() -> None:
    with pytest.raises(ValueError, match="equal_high_n"):
        run_lockstep(ARM, with_auto_run(CONTROL), BUS, SIM,
                     ExperimentPlan(equal_high_n=CONTROL.max_tension_n + 1.0))


def test_out_dir_under_configs_is_refused(capsys) -> None:
    assert main(["calibrate", "--lockstep", "--out", str(REPO / "configs" / "x")]) == 2
    assert "never overwritten" in capsys.readouterr().err


@pytest.mark.slow
def test_lockstep_calibration_writes_loadable_configs_close_to_the_plant(tmp_path: Path,
                                                                          capsys) -> None:
    out = tmp_path / "cal"
    assert main(["calibrate", "--lockstep", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary.keys() >= JSON_KEYS and summary["written"]
    assert summary["final_state"] == "READY"
    assert set(summary["experiments"]) == {"equal", "differential"}
    assert all(e["points"] > 50 and e["duration_s"] > 0.5
               for e in summary["experiments"].values())
    for name in ("arm.yaml", "control.yaml", "calibration.json", "calibration.png"):
        assert (out / name).is_file(), name
    arm = load_arm_config(out / "arm.yaml")
    control = load_control_config(out / "control.yaml")
    TensionController(arm, control)
    truth = SIM.arm
    assert arm.joint_stiffness == pytest.approx(truth.joint_stiffness, rel=0.03)
    assert arm.wire_spacing_m == pytest.approx(truth.wire_spacing_m, rel=0.03)
    assert arm.vertebra_mass_kg == pytest.approx(truth.vertebra_mass_kg, rel=0.05)
    assert arm.wire_compliance_m_per_n == pytest.approx(
        truth.wire_compliance_m_per_n + SIM.wires.series_compliance_m_per_n, rel=0.03)
    friction = summary["parameters"]["routing_friction_exponent"]["value"]
    assert friction == pytest.approx(SIM.friction.coefficient * math.pi / 2, rel=0.05)
    assert control.zero_pose_tip_angle_rad is not None
    # Read after a start-up with the calibrated configs (where friction leaves the arm
    # depends on them), not the experiments' own: the same simulated protractor, so the
    # same reading.
    assert control.zero_pose_tip_angle_rad == pytest.approx(
        zero_pose_after_startup(arm, control, BUS, SIM), abs=1e-9)
    assert "fitted by wirearm calibrate" in (out / "arm.yaml").read_text(encoding="utf-8")


def test_an_estop_during_an_experiment_aborts_with_the_drives_disabled() -> None:
    from drivers.wirearm_codec import DriveState, EStop, encode_estop
    from firmware_host.apps.calibrate import CalibrationSession, make_program
    from firmware_host.apps.lockstep_loop import LockstepLoop
    from firmware_host.core.state_machine import State
    from tests.loop_support import IDS

    control = with_auto_run(CONTROL)
    program = make_program(ARM, control, ExperimentPlan())
    with LockstepLoop(ARM, control, BUS, SIM, experiment=program) as loop:
        session = CalibrationSession(loop.executive, program)
        while not session.over:
            report, _ = loop.step()
            session.on_cycle(report)
            if program.status.phase == "differential" and program.status.leg == 0:
                loop.send_operator(encode_estop(IDS.estop, EStop(True, 0x20, 0)))
        for _ in range(10):
            loop.step()
        assert loop.executive.machine.state is State.ESTOP
        assert all(drive.status().state is DriveState.DISABLED  # type: ignore[union-attr]
                   for drive in loop.executive.drives)
    assert session.abort_reason is not None and "ESTOP" in session.abort_reason
    assert session.run.samples and not program.status.done
    with pytest.raises(CalibrationAbortedError, match="nothing was written"):
        session.result()


def test_on_a_bus_where_nothing_answers_the_device_timeout_aborts_and_writes_nothing(
        tmp_path: Path, capsys) -> None:
    control_yaml = (REPO / "configs" / "control.yaml").read_text(encoding="utf-8")
    short = tmp_path / "control.yaml"
    short.write_text(control_yaml.replace("device_wait_timeout_s: 5.0",
                                          "device_wait_timeout_s: 0.2"), encoding="utf-8")
    out = tmp_path / "out"
    status = main(["calibrate", "--bus", "virtual", "--channel", f"calibrate-{tmp_path.name}",
                   "--control-config", str(short), "--out", str(out), "--json"])
    assert status == 1
    assert not out.exists()
    summary = json.loads(capsys.readouterr().out)
    assert "DEVICE_TIMEOUT" in summary["refused"] and summary["out_dir"] is None
