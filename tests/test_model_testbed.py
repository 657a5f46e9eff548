"""The model-based testbed (toolchain/sim/model_testbed.py): closed-loop runs of any system from
its models, the calibrated noise and its own logs, attacked at the points its topology has."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import REPO
from toolchain.cli import main
from toolchain.sim.model_testbed import BatchAttacks, model_testbed
from toolchain.sim.scenarios import attack_points, scenario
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


def test_runs_stepped_together_are_the_runs_alone(testbed):
    """run_batch (what localize runs) gives each run's log as run gives it alone, whatever the
    runs' windows, magnitudes and seeds: a masquerade (frames within periods), an actuator
    attack under load."""
    system, tb = testbed
    for name in ("S4", "S7"):
        scens = [scenario(name, 8.0, magnitude=m, attack_window=w, system=system)
                 for m, w in ((0.08, (2.03, 5.0)), (0.12, (3.0, 6.47)), (0.10, (1.5, 7.2)))]
        together = tb.run_batch(scens, 8.0, [5, 6, 7])
        for scen, seed, log in zip(scens, (5, 6, 7), together):
            alone = tb.run(scen, 8.0, seed).samples
            assert np.allclose(log.samples.to_numpy(float), alone.to_numpy(float), rtol=0, atol=1e-9)


def test_an_attacker_sends_from_the_attack_start_not_from_a_period_start(testbed):
    """As the physics testbeds' attacker: every period / rate from the attack's start, so the
    first attacked period holds only the frames after it, and that period's sample is marked
    attacked."""
    system, tb = testbed
    s4 = scenario("S4", 30.0, attack_window=(10.035, 20.0), system=system)
    attacks = BatchAttacks([s4])
    period = system.sample_time
    k = int(10.035 // period)
    on = attacks.active(k * period, period)
    frames = attacks.frames(s4.attacks[0].signal, on, k * period, period, system.platform.injection_rate)[0]
    interval = period / system.platform.injection_rate
    expected = [10.035 + j * interval - k * period for j in range(20) if k * period <= 10.035 + j * interval < (k + 1) * period]
    assert np.allclose(frames[np.isfinite(frames)], expected) and 0 < len(expected) < system.platform.injection_rate
    log = tb.run(s4, 30.0, 1).samples
    assert log["true_attack"].to_numpy().nonzero()[0][0] == k


def test_a_command_held_in_parts_of_a_period_steps_the_plant_by_its_continuous_equivalent(testbed):
    """A command held at one value for the whole period, split into parts, steps the model as
    its own discrete step does; held at two values, between the two whole-period steps (the
    motor's loop responds monotonically)."""
    system, tb = testbed
    g = next(g for g in tb.generators if tb._continuous(g) is not None)
    m, period = g.detector.model, system.sample_time
    x = np.random.default_rng(0).normal(size=(2, m.n_states))
    u = np.array([[0.3] * len(m.inputs), [0.3] * len(m.inputs)])
    command = m.inputs[0]
    segments = {command: (np.array([[0.4 * period, 0.6 * period]] * 2), np.array([[0.3, 0.3], [0.3, 0.9]]))}
    inputs_for = lambda cmds: np.column_stack([cmds[command]] + [u[:, i] for i in range(1, len(m.inputs))])  # noqa: E731
    rows, stepped = tb._within_period(g, segments, x, inputs_for)
    assert rows.all()
    assert np.allclose(stepped[0], m.A @ x[0] + m.B @ u[0], atol=1e-9)
    low, high = m.A @ x[1] + m.B @ u[1], m.A @ x[1] + m.B @ np.r_[0.9, u[1, 1:]]
    assert np.all((stepped[1] >= np.minimum(low, high) - 1e-9) & (stepped[1] <= np.maximum(low, high) + 1e-9))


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
