"""idtool assess: the stealthy attacker's bound, checked against an independent simulation of
the closed loop (python-control) and against a dense solve of the same program."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np
import pytest

from tests.conftest import real_data
from tests.synthetic import first_order
from toolchain.assess import dense_bound, deviation_model, statistic_limits, stealthy_bound
from toolchain.cli import main
from toolchain.detectors.artifact import load_detectors, load_model
from toolchain.detectors.detector import generating_loops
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
