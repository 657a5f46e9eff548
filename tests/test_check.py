"""`idtool check`: a description validated against its DBC and logs, and what each stage will be
able to do, said before any stage runs."""

from __future__ import annotations

import json

import pandas as pd

from tests.conftest import REPO
from toolchain.cli import main


def test_check_says_what_each_stage_can_do_and_why_not(capsys):
    assert main(["check", "--system", "stm32_motor"]) == 0
    out = capsys.readouterr().out
    assert "localize: the model-based testbed" in out
    assert "S4 not run: no CAN: nothing to inject frames into" in out
    assert "S10 not run: no controller loop" in out and "S2 not run" not in out
    assert "calibrate: fixed thresholds only (no context signal" in out
    assert main(["check", "--system", "lane_keeping", str(REPO / "datasets" / "lane_keeping" / "nominal.log")]) == 0
    out = capsys.readouterr().out
    assert "localize: the physics testbed (lane_keeping)" in out and "not run" not in out
    assert "nominal.log: 3000 samples" in out and "ids_on_frame" in out


def test_check_names_a_loop_no_log_can_identify_and_refuses_a_bad_log(tmp_path, capsys):
    table = pd.read_csv(REPO / "datasets" / "dc_motor" / "nominal.csv").drop(columns=["current"])
    table.to_csv(tmp_path / "no_current.csv", index=False)
    assert main(["check", "--system", "dc_motor", str(tmp_path / "no_current.csv")]) == 0
    out = capsys.readouterr().out
    assert "identify current: cannot: no log has all of current, pwm" in out
    assert "identify speed: from" in out and "absent current" in out
    (tmp_path / "bad.csv").write_text("t,setpoint,speed,pwm\n0,1,2,3\n0.05,1,x,3\n")
    assert main(["check", "--system", "dc_motor", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv:line 3" in err and "Traceback" not in err


def test_check_says_what_the_frame_timing_catches_per_message_and_where_it_is_weak(tmp_path, capsys):
    """From calibration.json alone: each message's thresholds, the clock-rate step it alarms
    beyond (DC motor) or why its rate is not judged (lane keeping: too few blocks)."""
    assert main(["check", "--system", "dc_motor", "--calibration", str(REPO / "generated" / "calibration.json")]) == 0
    out = capsys.readouterr().out
    assert out.count("rate step > ") == 4 and "speed (0x110, period" in out and "error frames: more than 1" in out
    lane = REPO / "generated" / "lane_keeping" / "calibration.json"
    assert main(["check", "--system", "lane_keeping", "--calibration", str(lane)]) == 0
    assert "weak: its clock rate is not judged: the logs hold" in capsys.readouterr().out
    bare = json.loads(lane.read_text())
    del bare["timing"]
    (tmp_path / "c.json").write_text(json.dumps(bare))
    assert main(["check", "--system", "lane_keeping", "--calibration", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "frame timing (" in out and "not judged (calibrated without frames" in out
