"""The model-based testbed (toolchain/sim/model_testbed.py): closed-loop runs of any system from
its models, the calibrated noise and its own logs, attacked at the points its topology has."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import REPO
from toolchain.cli import main
from toolchain.sim.model_testbed import attack_points, model_testbed
from toolchain.sim.scenarios import scenario
from toolchain.system import load_system

GEN = REPO / "generated"


@pytest.fixture(scope="module")
def testbed(monkeypatch_module):
    system = load_system("dc_motor")
    return system, model_testbed(system, GEN / "calibration.json", GEN / "model.json")


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    mp.chdir(REPO)  # calibration.json names its logs relative to the checkout
    yield mp
    mp.undo()


def test_runs_are_reproducible_and_look_like_the_logs_they_replay(testbed):
    system, tb = testbed
    a, b = (tb.run(scenario("nominal", 30.0, system=system), 30.0, 7).samples for _ in range(2))
    assert a.equals(b)
    assert not a.equals(tb.run(scenario("nominal", 30.0, system=system), 30.0, 8).samples)
    assert list(a.columns) == ["t", *system.signals, "true_speed", "true_attack"] and len(a) == 600
    tracking = np.abs(a["speed"] - a["setpoint"])[100:]
    assert np.median(tracking) < 10  # the identified PI tracks the replayed setpoint as on the bench
    assert (np.round(a["pwm"]) == a["pwm"]).all() and a["pwm"].between(0, 255).all()  # integer, clamped commands


def test_each_attack_point_changes_what_its_receivers_see(testbed):
    system, tb = testbed
    window = (10.0, 20.0)
    runs = {name: tb.run(scenario(name, 30.0, attack_window=window, system=system), 30.0, 3).samples
            for name in ("S2", "S10", "S12", "S6")}
    during = (runs["S2"]["t"] >= 10.5) & (runs["S2"]["t"] < 20.0)
    bias = runs["S2"]["speed"][during] / runs["S2"]["true_speed"][during]
    assert np.median(bias) == pytest.approx(1.10, abs=0.01)  # the sensor's value, as the IDS sees it
    assert np.abs(runs["S10"]["speed"] - runs["S10"]["true_speed"]).max() < 0.01  # the IDS sees the true one
    assert (runs["S10"]["true_attack"] == 1).sum() == 200
    assert attack_points(system)["masquerade"] is None


def test_a_masquerade_is_more_frames_than_an_internal_attack(testbed):
    """The controller computes on each of the attacker's speed frames (controller_trigger
    each_frame), so a sensor masquerade moves the commands the IDS sees beyond what the same
    bias at the sensor does; the speed the IDS samples is the forged one in both."""
    system, tb = testbed
    window = (10.0, 20.0)
    s2, s4 = (tb.run(scenario(name, 30.0, attack_window=window, system=system), 30.0, 3).samples
              for name in ("S2", "S4"))
    during = (s2["t"] >= 10.5) & (s2["t"] < 20.0)
    assert np.median(s4["speed"][during] / s4["true_speed"][during]) == pytest.approx(1.10, abs=0.01)
    assert (s2["pwm"][~during & (s2["t"] < 10.0)] == s4["pwm"][~during & (s4["t"] < 10.0)]).all()
    assert np.abs(s4["pwm"][during] - s2["pwm"][during]).mean() > 5  # counts: ten controller steps a period


def test_localize_on_the_model_testbed_says_which_testbed_and_what_it_ran(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(REPO)
    out = tmp_path / "loc.json"
    assert main(["localize", "--testbed", "model", "--runs", "2", "-o", str(out)]) == 0
    loc = json.loads(out.read_text())
    assert loc["testbed"] == "model" and loc["scenarios_not_run"] == {} and len(loc["scenarios_run"]) == 14
    s8 = loc["quality"]["scenarios"]["S8"]
    assert s8["detection_rate"] == 1.0
    assert main(["localize", "--testbed", "model", "--clocks", "realistic", "--runs", "2", "-o", str(out)]) == 2
    assert "the model-based testbed has no bus timing" in capsys.readouterr().err
