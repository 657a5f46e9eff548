"""idtool assess: the stealthy attacker's bound, checked against an independent simulation of
the closed loop (python-control) and against a dense solve of the same program."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np
import pandas as pd
import pytest

from tests.conftest import real_data
from tests.synthetic import first_order
from toolchain.assess import cusum_threshold, dense_bound, deviation_model, has_cusum, statistic_limits, stealthy_bound
from toolchain.calibrate import cusum
from toolchain.calibrate.cusum import CUSUM_SHIFT
from toolchain.calibrate.impact import impact_choice
from toolchain.cli import main
from toolchain.detectors.artifact import load_detectors, load_model
from toolchain.detectors.detector import generating_loops
from toolchain.sim.scenarios import read_attack_file
from toolchain.stealth_check import check_entry
from toolchain.system import load_system

REPO = Path(__file__).resolve().parents[1]
GENERATED = {"dc_motor": REPO / "generated", "lane_keeping": REPO / "generated" / "lane_keeping"}
HORIZON = 40  # samples: short, the tests' budget


def _setup(system_name):
    system = load_system(system_name)
    model_data = load_model(GENERATED[system_name] / "model.json", system)
    detectors = load_detectors(GENERATED[system_name] / "calibration.json", system, model_data)
    return system, detectors, generating_loops(system, detectors)


def _statistics(dev, detectors, attack):
    """Each detector's statistic over the attack, from python-control's own simulation of the
    closed loop (not the program's recursion), as the IDS computes it; and the true outputs."""
    sys_ = control.ss(dev.A, dev.B, dev.C, dev.D, True)
    u = np.append(attack, 0.0)  # the residuals are judged one sample past the attack
    out = control.forced_response(sys_, T=np.arange(len(u)), U=u).outputs
    out = np.atleast_2d(out)
    stats = {}
    for name, rows in dev.residuals.items():
        det = detectors[name]
        W, level, deadband = statistic_limits(det, None, 0.0)
        r = out[rows]
        if deadband:
            stats[name] = (np.abs(r[0]) - deadband, level / W[0, 0])
            continue
        z = W @ r
        if det.window_weights:
            w = np.asarray(det.window_weights)
            k = len(w)
            s = np.array([abs(sum(w[j] * z[0, i - k + 1 + j] for j in range(k) if i - k + 1 + j >= 0)) for i in range(len(u))])
        else:
            power = np.sum(z ** 2, axis=0)
            s = np.sqrt(np.array([power[max(0, i - det.window + 1):i + 1].sum() for i in range(len(u))]))
        stats[name] = (s, level)
    return stats, out


@pytest.mark.parametrize("system_name,point,signal", [("dc_motor", "sensor_output", "speed"),
                                                       ("dc_motor", "actuator_input", "pwm"),
                                                       ("lane_keeping", "sensor_output", "yaw_error")])
def test_the_worst_attack_raises_no_alarm_reaches_the_bound_and_alarms_scaled_by_1_2(system_name, point, signal):
    system, detectors, generators = _setup(system_name)
    dev = deviation_model(system, detectors, point, signal, generators)
    output = system.roles.plant_outputs[0]
    bound = stealthy_bound(dev, detectors, output, [HORIZON])
    assert 0 < bound.deviation[-1] < np.inf
    stats, out = _statistics(dev, detectors, bound.attack)
    for name, (s, level) in stats.items():
        assert np.max(s) <= level * (1 + 1e-5) + 1e-9, (name, float(np.max(s)), level)
    reached = out[dev.true_outputs[output]][HORIZON]
    assert reached == pytest.approx(bound.deviation[-1], rel=1e-4)
    louder, _ = _statistics(dev, detectors, 1.2 * bound.attack)
    assert any(np.max(s) > level * (1 + 1e-3) for s, level in louder.values())  # it was at the edge


def test_the_structured_program_equals_a_dense_solve_over_the_impulse_response():
    """The naive formulation (assess.dense_bound): the attack alone as the variable, every
    residual a dense lower-triangular Toeplitz of the impulse response; the same optimum."""
    system, detectors, generators = _setup("dc_motor")
    dev = deviation_model(system, detectors, "sensor_output", "speed", generators)
    N = 25
    structured = stealthy_bound(dev, detectors, "speed", [N]).deviation[-1]
    dense = dense_bound(dev, detectors, "speed", N, box=1e4)
    assert structured == pytest.approx(dense, rel=1e-4)


def test_an_attack_the_output_does_not_feel_gives_no_deviation():
    """The DC motor's current sensor reaches neither the controller nor the speed."""
    system, detectors, generators = _setup("dc_motor")
    dev = deviation_model(system, detectors, "sensor_output", "current", generators)
    assert stealthy_bound(dev, detectors, "speed", [HORIZON]).deviation == [0.0]


@pytest.mark.parametrize("system_name", ["dc_motor", "lane_keeping"])
def test_assess_writes_the_same_assessment_twice_and_says_each_bound(system_name, tmp_path, capsys):
    root = GENERATED[system_name]
    args = ["assess", "--system", system_name, "--horizon", "1", "--calibration", str(root / "calibration.json"),
            "--model", str(root / "model.json")]
    assert main([*args, "-o", str(tmp_path / "a.json")]) == 0
    said = capsys.readouterr().out
    assert main([*args, "-o", str(tmp_path / "b.json")]) == 0
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    data = json.loads((tmp_path / "a.json").read_text())
    points = {e["point"] for e in data["entries"]}
    assert {"sensor_output", "actuator_input", "controller_input", "controller_output"} <= points
    assert all(e["bound"] is not None and e["bound"] >= 0 for e in data["entries"])
    assert all(len(e["attack"]) == round(1 / load_system(system_name).sample_time) for e in data["entries"])
    assert f"{len(data['entries'])} bounds in" in said and data["approximations"]


def test_assess_refuses_a_bad_margin_in_one_line(tmp_path, capsys):
    assert main(["assess", "--horizon", "1", "--margin", "1.5", "-o", str(tmp_path / "a.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("idtool: error: --margin: must be in [0, 1)") and "Traceback" not in err
    assert not (tmp_path / "a.json").exists()


@pytest.mark.parametrize("system_name", ["dc_motor", "lane_keeping"])
def test_the_deviation_models_residuals_are_the_detectors_own_on_its_bus_values(system_name):
    """Each detector block of the closed loop is the detector's filter: fed the bus values the
    deviation model computes, the detector's own residual generator (kalman, lfilter) gives the
    model's residual rows."""
    system, detectors, generators = _setup(system_name)
    rng = np.random.default_rng(0)
    for point in ("sensor_output", "actuator_input"):
        signal = system.roles.plant_outputs[0] if point == "sensor_output" else system.roles.plant_inputs[0]
        dev = deviation_model(system, detectors, point, signal, generators)
        attack = rng.standard_normal(60)
        out = np.atleast_2d(control.forced_response(control.ss(dev.A, dev.B, dev.C, dev.D, True),
                                                    T=np.arange(60), U=attack).outputs)
        bus = {s: out[row] for s, row in dev.bus.items()}
        bus.update({s: np.zeros(60) for s in system.signals if s not in bus})  # a setpoint, a lane offset: unmoved
        for name, det in detectors.items():
            m = det.model
            u = -bus[m.inputs[1]] if m.input_transform == "error" else np.column_stack([bus[s] for s in m.inputs])
            if det.signal_model == "adaptive":
                u = u * det.adaptive_map["intercept"]
            if det.signal_model == "additive":
                u = np.column_stack([u, np.zeros(len(u))])
            y = np.column_stack([bus[s] for s in m.outputs])
            expected = det.filt.residuals(u, y)
            np.testing.assert_allclose(out[dev.residuals[name]].T, expected, rtol=1e-7, atol=1e-9, err_msg=name)


def _stm32_bounds(tmp_path, csv) -> dict[str, float]:
    """identify, calibrate and assess the STM32 motor (no controller, no CAN) on one log."""
    model, cal, out = tmp_path / "model.json", tmp_path / "calibration.json", tmp_path / "assessment.json"
    assert main(["identify", "--system", "stm32_motor", str(csv), "-o", str(model)]) == 0
    assert main(["calibrate", "--system", "stm32_motor", str(csv), "--pfa", "1e-3", "--model", str(model),
                 "-o", str(cal)]) == 0
    assert main(["assess", "--system", "stm32_motor", "--horizon", "5", "--calibration", str(cal), "--model", str(model),
                 "-o", str(out)]) == 0
    return {e["point"]: e["bound"] for e in json.loads(out.read_text())["entries"]}


def _assert_open_loop_bounds(bounds: dict[str, float]) -> None:
    # no controller: a sensor attack fools the IDS but never moves the plant; an actuator attack
    # moves it as far as the speed residual lets it
    assert bounds["sensor_output"] == 0.0
    assert 0.0 < bounds["actuator_input"] < np.inf


def test_without_a_controller_an_actuator_attack_moves_the_plant_and_a_sensor_attack_does_not(tmp_path, capsys):
    csv = tmp_path / "motor.csv"
    u, y = first_order(3000, 0.84, 0.181, (-12, 12), 10, 0.05, 1)  # the STM32 motor's identified pole and gain
    csv.write_text("SWV ITM Data Console - ITM Port: 0\n"
                   + "".join(f"{(k + 1) * 0.01:.6f}, {u[k]:.6f}, {y[k]:.6f}\n" for k in range(len(u))))
    _assert_open_loop_bounds(_stm32_bounds(tmp_path, csv))


def test_the_real_stm32_motor_has_an_actuator_bound_and_no_sensor_one(tmp_path, capsys):
    """Measured data nobody here made (github.com/guanlunlu/motor_system_identification)."""
    _assert_open_loop_bounds(_stm32_bounds(tmp_path, real_data("dc-motor-stm32", "random_input_rsp.csv")))


def test_the_cusum_on_top_is_kept_silent_and_can_only_lower_the_bound():
    """The CUSUM's linear envelope constraints: the worst attack with the CUSUM on top leaves the
    CUSUM as calibrate runs it (calibrate.cusum.run) silent on the normalized residual, and the
    bound is at most the one without."""
    system, detectors, generators = _setup("dc_motor")
    dev = deviation_model(system, detectors, "sensor_output", "speed", generators)
    h = cusum_threshold(1e-6)
    plain = stealthy_bound(dev, detectors, "speed", [HORIZON]).deviation[-1]
    stacked = stealthy_bound(dev, detectors, "speed", [HORIZON], cusum_h=h)
    assert 0 < stacked.deviation[-1] <= plain * (1 + 1e-6)
    _, out = _statistics(dev, detectors, stacked.attack)
    louder_out = _statistics(dev, detectors, 1.5 * stacked.attack)[1]
    checked = 0
    for name, rows in dev.residuals.items():
        det = detectors[name]
        if not has_cusum(det):
            continue
        sigma = np.sqrt(det.filt.Sigma[0, 0])
        assert not cusum.run(out[rows][0] / sigma * (1 - 1e-6), CUSUM_SHIFT / 2, h).any(), name
        checked += 1
    assert checked >= 2  # the speed and armature loops
    assert any(cusum.run(louder_out[rows][0] / np.sqrt(detectors[name].filt.Sigma[0, 0]), CUSUM_SHIFT / 2, h).any()
               for name, rows in dev.residuals.items() if has_cusum(detectors[name])) or plain > stacked.deviation[-1]


def test_assess_writes_each_worst_attack_as_a_file_simulate_reads(tmp_path, capsys):
    root = GENERATED["dc_motor"]
    assert main(["assess", "--horizon", "1", "--points", "sensor_output", "--calibration", str(root / "calibration.json"),
                 "--model", str(root / "model.json"), "-o", str(tmp_path / "a.json")]) == 0
    data = json.loads((tmp_path / "a.json").read_text())
    entry = next(e for e in data["entries"] if e["signal"] == "speed")
    path = tmp_path / entry["attack_file"]
    system = load_system("dc_motor")
    (attack,) = read_attack_file(path, system, 5.0, 1.2)
    assert (attack.point, attack.signal, attack.kind) == ("sensor_output", "speed", "sequence")
    np.testing.assert_allclose(attack.profile, entry["attack"], rtol=1e-10)  # the JSON holds 12 digits, the file all
    assert attack.stop == pytest.approx(5.0 + len(entry["attack"]) * system.sample_time)
    assert attack.apply(100.0, t=5.0 + 3 * system.sample_time) == pytest.approx(100.0 + 1.2 * entry["attack"][3])
    out = tmp_path / "run.csv"
    assert main(["simulate", "--scenario", "nominal", "--duration", "8", "--attack-file", str(path), "--attack-start", "5",
                 "-o", str(out)]) == 0
    truth = pd.read_csv(out)["true_attack"].to_numpy()
    assert truth.sum() == len(entry["attack"]) and truth[round(5.0 / system.sample_time)] == 1


@pytest.mark.parametrize("text,problem", [
    ("t_s,offset\n0,1\n", "line 1: expected the header point,signal,t_s,offset"),
    ("point,signal,t_s,offset\nsensor_output,torque,0,1\n", "line 2: unknown signal 'torque'"),
    ("point,signal,t_s,offset\nsensor_output,speed,0,1\nsensor_output,speed,0.2,1\n",
     "line 3: t_s must step by the sample time 0.05 s from 0: expected 0.05, got 0.2"),
    ("point,signal,t_s,offset\nsensor_output,speed,0,nan\n", "line 2: t_s and offset must be finite"),
    ("point,signal,t_s,offset\nbetween,speed,0,1\n", "line 2: unknown attack point 'between'"),
])
def test_a_bad_attack_file_is_refused_in_one_line(tmp_path, capsys, text, problem):
    path = tmp_path / "attack.csv"
    path.write_text(text)
    assert main(["simulate", "--scenario", "nominal", "--duration", "2", "--attack-file", str(path),
                 "-o", str(tmp_path / "run.csv")]) == 2
    err = capsys.readouterr().err
    assert f"{path}:{problem}" in err and "Traceback" not in err
    assert not (tmp_path / "run.csv").exists()


def test_the_worst_attack_in_the_noisy_physics_testbed_is_silent_with_a_margin_and_loud_scaled():
    """The check `make bench` runs with 50 runs, on a 2 s attack: with a noise margin of 0.7 the
    attack raises no alarm in at least 95 % of noisy runs and moves the speed by the bound (the
    twin runs' difference, within 20 % in the median); noise-free-tight (margin 0) and scaled by
    1.2, it alarms in most runs."""
    system, detectors, generators = _setup("dc_motor")
    dev = deviation_model(system, detectors, "sensor_output", "speed", generators)
    runs = 20
    for margin, scale, silent_at_least, loud_at_least in ((0.7, 1.0, 0.95, 0.0), (0.0, 1.2, 0.0, 0.5)):
        b = stealthy_bound(dev, detectors, "speed", [HORIZON], margin)
        entry = {"point": "sensor_output", "signal": "speed", "output": "speed", "bound": b.deviation[-1],
                 "attack": b.attack.tolist()}
        c = check_entry(system, GENERATED["dc_motor"] / "calibration.json", GENERATED["dc_motor"] / "model.json",
                        entry, runs=runs, scale=scale)
        assert c.silent_share >= silent_at_least and 1 - c.silent_share >= loud_at_least, (margin, c.silent)
        assert c.false_alarm_runs == 0
        assert 0.8 <= c.reached_share <= 1.25, (margin, c.reached_share)


def test_impact_chooses_the_smallest_bound_among_the_options_that_meet_the_target():
    options = [("a", {"S2_detected": True, "S3_detected": True, "load_false_alarm_rate": 0.0,
                      "stealthy_bound": {"bound": 6.0}}),
               ("b", {"S2_detected": True, "S3_detected": True, "load_false_alarm_rate": 0.5,
                      "stealthy_bound": {"bound": 1.0}}),  # too many false alarms under load
               ("c", {"S2_detected": True, "S3_detected": False, "load_false_alarm_rate": 0.0,
                      "stealthy_bound": {"bound": 2.0}}),  # misses S3
               ("d", {"S2_detected": True, "S3_detected": True, "load_false_alarm_rate": 0.0,
                      "stealthy_bound": {"bound": 4.0}}),
               ("e", {"S2_detected": True, "S3_detected": True, "load_false_alarm_rate": 0.0,
                      "stealthy_bound": {"bound": None}})]  # unbounded
    assert impact_choice(options, 1e-6)[0] == "d"
    assert impact_choice(options[1:3], 1e-6) is None
    tie = ("f", {**options[3][1], "stealthy_bound": {"bound": 4.0 * (1 + 1e-5)}})  # the solver's rounding
    assert impact_choice([options[3], tie], 1e-6, current="f")[0] == "f"  # the default keeps a tie
    assert impact_choice([tie, options[3]], 1e-6)[0] == "f"


def test_calibrate_refuses_choosing_by_impact_without_bounds(capsys):
    assert main(["calibrate", "--pfa", "1e-6", "--choose-by", "impact", "--impact-horizon", "0", "-o", "x.json"]) == 2
    err = capsys.readouterr().err
    assert "--choose-by: impact needs the stealthy bounds" in err and "Traceback" not in err


@pytest.mark.parametrize("system_name", ["dc_motor", "lane_keeping"])
def test_the_committed_calibration_compares_the_papers_detectors_with_idtools(system_name):
    """calibration.json's comparison at the same P: the paper's plant-only baseline leaves the
    untrusted controller's input open (unbounded); idtool's chosen detectors bound every point,
    no looser than the paper's context-aware methods; the CUSUM on top never loosens a bound."""
    impact = json.loads((GENERATED[system_name] / "calibration.json").read_text())["impact"]
    rows = {r["detectors"].split(":")[0].split(" (")[0]: r for r in impact["rows"]}
    assert rows["the paper's baseline"]["bound"] is None
    chosen = rows["idtool's chosen detectors"]
    assert chosen["bound"] is not None and chosen["with_cusum"] <= chosen["bound"] * (1 + 1e-6)
    paper = [r for k, r in rows.items() if k.startswith("the paper's adaptive")]
    assert paper and all(chosen["bound"] <= r["bound"] * (1 + 1e-6) for r in paper)


def test_the_auto_margin_keeps_the_worst_attack_silent_in_the_physics_testbed(tmp_path):
    """--margin auto reads the margin off the calibration's own nominal residuals; the physics
    testbed's runs (the noise the calibration logs came from) then stay silent (measured: 19 of
    20 for both attacks; at margin 0 none is)."""
    root = GENERATED["dc_motor"]
    out = tmp_path / "a.json"
    assert main(["assess", "--horizon", "2", "--margin", "auto", "--context", "nominal", "--points",
                 "sensor_output,actuator_input", "--calibration", str(root / "calibration.json"),
                 "--model", str(root / "model.json"), "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["margin"] == "auto" and data["context"] == "nominal" and data["worst_context"] is None
    system = load_system("dc_motor")
    for entry in [e for e in data["entries"] if e["signal"] in ("speed", "pwm")]:
        assert 0.2 < entry["margin"] < 0.9
        c = check_entry(system, root / "calibration.json", root / "model.json", entry, runs=20)
        assert c.silent_share >= 0.85 and 0.8 <= c.reached_share <= 1.25, (entry["signal"], c.silent, c.reached_share)


@pytest.mark.parametrize("edit,problem", [
    (lambda d: d["entries"][0].update(bound=-1.0), "entries[0].bound: must be >= 0"),
    (lambda d: d["entries"][0].update(unbounded=True), "entries[0].unbounded: must be true exactly where the bound is null"),
    (lambda d: d["entries"][0].update(attack_file="../../etc/x.csv"), "entries[0].attack_file: must be a path beside"),
    (lambda d: d["entries"][0].update(output="pwm"), "entries[0].output: must be a plant output"),
])
def test_the_report_refuses_a_hand_edited_assessment(tmp_path, capsys, edit, problem):
    root = GENERATED["dc_motor"]
    out = tmp_path / "a.json"
    assert main(["assess", "--horizon", "0.5", "--points", "sensor_output", "--calibration", str(root / "calibration.json"),
                 "--model", str(root / "model.json"), "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    edit(data)
    out.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["report", "--calibration", str(root / "calibration.json"), "--model", str(root / "model.json"),
                 "--localization", str(root / "localization.json"), "--assessment", str(out),
                 "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert f"{out}:{problem}" in err and "Traceback" not in err


def test_choose_by_impact_keeps_the_smallest_bound_among_the_options_that_meet_the_target(tmp_path, capsys):
    out = tmp_path / "calibration.json"
    assert main(["calibrate", "--pfa", "1e-6", "--model", str(GENERATED["dc_motor"] / "model.json"),
                 "--choose-by", "impact", "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert "stealthy bound" in said and "the paper's baseline" in said
    data = json.loads(out.read_text())
    checked = 0
    for name, det in data["detectors"].items():
        options = det["report"]["options"]
        if len(options) < 2:
            continue
        eligible = [o for o in options if o.get("S2_detected", True) and o.get("S3_detected", True)
                    and o["load_false_alarm_rate"] <= 1e-6]
        chosen = next(o for o in options if (o["estimation"], o["threshold"]) == (det["estimation"]["kind"],
                                                                                   det["threshold"]["kind"]))
        if eligible:
            assert chosen in eligible, name
            assert all(chosen["stealthy_bound"]["bound"] <= o["stealthy_bound"]["bound"] * (1 + 1e-3) + 1e-12
                       for o in eligible if o["stealthy_bound"]["bound"] is not None), name
            checked += 1
    assert checked >= 2
