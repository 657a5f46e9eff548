"""`idtool identify`: estimator accuracy, the reference system's physics, refusals, the artifact."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.signal import lfilter

from tests.conftest import real_data
from toolchain.cli import main
from toolchain.errors import NumericalError
from toolchain.ident.checks import require_usable
from toolchain.ident.identify import IdentifyOptions, identify
from toolchain.ident.lti import StateSpaceModel, observable_canonical
from toolchain.ident.polynomial import Structure, arx, iv, output_error
from toolchain.sim import Attack, TestbedProfile, scenario, simulate, write_outputs
from toolchain.sim.scenarios import with_extra
from toolchain.system import load_system

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor"
REFERENCE_LOGS = [DATASET / "openloop.csv", DATASET / "nominal.csv", DATASET / "load.csv"]


def _first_order_data(n: int, seed: int, a=0.91, b=0.095, sigma=0.05):
    """The notes' benchmark: u a random 0/1 signal held 1-10 samples, y = x + v."""
    rng = np.random.default_rng(seed)
    u = np.zeros(n)
    k = 0
    while k < n:
        hold = int(rng.integers(1, 11))
        u[k:k + hold] = rng.integers(0, 2)
        k += hold
    x = lfilter([0, b], [1, -a], u)
    return u, x + sigma * rng.standard_normal(n)


@pytest.mark.parametrize("seed", range(5))
def test_output_error_meets_the_accuracy_target_at_2000_samples(seed):
    u, y = _first_order_data(2000, seed)
    model = output_error([(u, y)], Structure(1, 1, 1))
    assert abs(-model.f[0] - 0.91) <= 0.005
    assert abs(model.b[0] / 0.095 - 1) <= 0.02


def test_least_squares_is_biased_and_so_not_the_default():
    u, y = _first_order_data(20_000, 0)
    assert abs(-arx([(u, y)], Structure(1, 1, 1)).f[0] - 0.91) > 0.02
    assert abs(-iv([(u, y)], Structure(1, 1, 1)).f[0] - 0.91) < 0.005


def test_output_error_at_a_million_samples():
    u, y = _first_order_data(1_000_000, 1)
    model = output_error([(u, y)], Structure(1, 1, 1))
    assert abs(-model.f[0] - 0.91) <= 0.001
    assert model.std()[1] < 1e-4  # the reported uncertainty shrinks with N


def test_second_order_poles_and_dc_gain_are_recovered():
    rng = np.random.default_rng(3)
    u = np.repeat(rng.integers(0, 2, 3000), 3).astype(float)
    den = np.poly([0.94, 0.68])
    num = [0, 0.0602, 0.0392]
    y = lfilter(num, den, u) + 0.01 * rng.standard_normal(len(u))
    model = output_error([(u, y)], Structure(2, 2, 1))
    np.testing.assert_allclose(sorted(model.poles().real), [0.68, 0.94], atol=0.01)
    assert model.dc_gain() == pytest.approx(sum(num) / den.sum(), rel=0.02)


def test_segments_with_their_own_initial_state_and_an_offset_combine():
    segs = []
    for seed in range(3):
        u, y = _first_order_data(1500, seed)
        x0 = 3.0 * (seed + 1)  # each segment starts from its own state
        segs.append((u, y + 7.0 + x0 * 0.91 ** np.arange(len(y))))
    model = output_error(segs, Structure(1, 1, 1))
    assert abs(-model.f[0] - 0.91) <= 0.005 and model.offset == pytest.approx(7.0, abs=0.05)


def test_observable_form_is_the_papers_first_order_model():
    u, y = _first_order_data(2000, 0)
    poly = output_error([(u, y)], Structure(1, 1, 1))
    ss = observable_canonical(poly, 0.05, ["u"], ["y"])
    assert ss.A[0, 0] == pytest.approx(-poly.f[0]) and ss.B[0, 0] == pytest.approx(poly.b[0])
    assert ss.C.tolist() == [[1.0]] and ss.D.tolist() == [[0.0]]
    np.testing.assert_allclose(ss.simulate(u)[:, 0], poly.simulate(u), atol=1e-9)
    sys = ss.to_control()
    assert sys.dt == 0.05 and np.allclose(sys.poles(), ss.poles())
    assert StateSpaceModel.from_json(json.loads(json.dumps(ss.to_json()))).A.tolist() == ss.A.tolist()


@pytest.fixture(scope="module")
def reference():
    return identify(load_system("dc_motor"), REFERENCE_LOGS)


def test_reference_models_match_the_simulators_physics(reference, system):
    motor = TestbedProfile.from_system(system).motor
    tau = motor.inertia * motor.resistance / (motor.resistance * motor.viscous_friction
                                              + motor.torque_constant * motor.back_emf)
    mech_pole = math.exp(-system.sample_time / tau)
    gain_rpm_per_pwm = motor.steady_state_speed(motor.supply_voltage / 255) * 60 / (2 * math.pi)
    speed = reference.loops["speed"].report
    assert max(np.real(speed["poles"])) == pytest.approx(mech_pole, abs=0.003)
    assert speed["dc_gain"] == pytest.approx(gain_rpm_per_pwm, rel=0.01)
    assert speed["fit_percent"] > speed["noise_ceiling_percent"] - 0.5  # as good as the noise allows
    current = reference.loops["current"].report
    poles = sorted(np.real(current["poles"]))
    filter_pole = math.exp(-system.sample_time / motor.current_filter_tau)
    assert poles[-1] == pytest.approx(mech_pole, abs=0.01) and poles[-2] == pytest.approx(filter_pole, abs=0.02)
    pid = reference.loops["controller"].report["pid"]
    assert pid["Kp"] == pytest.approx(2.5, rel=0.01) and pid["Ki"] == pytest.approx(15.5, rel=0.01)
    assert abs(pid["Kd"]) < 0.01
    ctrl = reference.loops["controller"].model
    assert ctrl.D[0, 0] == pytest.approx(2.5 + 15.5 * 0.05, rel=0.01)  # D = Kp + Ki Ts = 3.275
    assert reference.loops["controller"].report["rows_saturated_excluded"] > 0
    amap = reference.adaptive["speed"]
    assert amap.d < 0 and amap.context_range[1] > 1.2  # c: the load's share of the current, A
    # the armature circuit: i = (V - K_e w) / R through the current sensor's RC filter, from every
    # log (exogenous_inputs: the load logs part PWM and speed)
    armature = reference.loops["armature"].report
    volts_per_pwm, rad_s_per_rpm = motor.supply_voltage / 255, 2 * math.pi / 60
    assert armature["dc_gain"][0] == pytest.approx([volts_per_pwm / motor.resistance,
                                                    -motor.back_emf * rad_s_per_rpm / motor.resistance], rel=0.02)
    assert armature["poles"][0] == pytest.approx(filter_pole, abs=0.01)


def test_closed_loop_plant_uses_the_setpoint_as_instrument(system):
    result = identify(system, [DATASET / "nominal.csv"])
    speed = result.loops["speed"]
    assert speed.method == "iv-setpoint" and "setpoint" in speed.report["closed_loop"]
    assert max(np.real(speed.report["poles"])) == pytest.approx(0.906, abs=0.01)
    assert speed.report["dc_gain"] == pytest.approx(1.0556, rel=0.02)


def test_model_json_is_deterministic_and_complete(tmp_path, capsys):
    out1, out2 = tmp_path / "a.json", tmp_path / "b.json"
    logs = [str(p) for p in REFERENCE_LOGS]
    assert main(["identify", *logs, "-o", str(out1)]) == 0
    capsys.readouterr()
    assert main(["identify", *logs, "-o", str(out2), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["models"]["speed"]["method"] == "oe"
    assert out1.read_bytes() == out2.read_bytes()
    data = json.loads(out1.read_text())
    assert data["Ts"] == 0.05 and set(data["models"]) == {"speed", "controller", "current", "armature"}
    for model in data["models"].values():
        assert {"A", "B", "C", "D", "inputs", "outputs", "method", "fit_percent"} <= set(model)
    assert data["models"]["controller"]["D"][0][0] > 3
    assert data["adaptive"]["speed"]["d"] < 0
    assert [f["sha256"] for f in data["source"]["files"]] == [
        __import__("hashlib").sha256(p.read_bytes()).hexdigest() for p in REFERENCE_LOGS]


def test_text_report_says_what_each_fit_is(capsys, tmp_path):
    assert main(["identify", *[str(p) for p in REFERENCE_LOGS], "-o", str(tmp_path / "m.json"),
                 "--plot", str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    assert "simulation on 3600 held-out samples" in out and "1-step prediction (not a simulation)" in out
    assert "noise ceiling" in out and "Kp = 2.50" in out and "B = d * c + e" in out
    assert (tmp_path / "plots" / "identify_speed.png").stat().st_size > 10_000


def _csv(tmp_path, name, **columns) -> Path:
    n = len(next(iter(columns.values())))
    table = pd.DataFrame({"t": np.round(np.arange(n) * 0.05, 9), **columns})
    path = tmp_path / name
    table.to_csv(path, index=False)
    return path


def test_refusals_name_the_reason(tmp_path, system):
    rng = np.random.default_rng(0)
    n = 3000
    u, y = _first_order_data(n, 0)
    cases = {
        "constant": (dict(pwm=np.full(n, 100.0), speed=100 + rng.normal(size=n), current=rng.normal(size=n)),
                     "input 'pwm' is constant"),
        "few transitions": (dict(pwm=np.r_[np.zeros(n // 2), np.ones(n - n // 2)] * 100,
                                 speed=100 + rng.normal(size=n), current=rng.normal(size=n)), "changes only 1 times"),
        "too short": (dict(pwm=u[:60] * 100, speed=y[:60], current=y[:60]), "too short"),
        "saturated": (dict(pwm=u * 100, speed=np.where(u > 0, 255.0, 0.0), current=y), "saturated or constant"),
    }
    for name, (columns, problem) in cases.items():
        path = _csv(tmp_path, f"{name}.csv", **columns)
        with pytest.raises(NumericalError, match=problem):
            identify(system, [path])


def test_unstable_result_is_refused(tmp_path, system):
    rng = np.random.default_rng(1)
    u = np.repeat(rng.integers(0, 2, 500), 4).astype(float)
    y = lfilter([0, 0.01], [1, -1.01], u)  # a diverging plant
    path = _csv(tmp_path, "diverging.csv", pwm=u, speed=y, current=y)
    with pytest.raises(NumericalError, match="unstable"):
        identify(system, [path])


def test_missing_loop_signals_and_cli_errors(tmp_path, capsys):
    u, y = _first_order_data(3000, 2)
    path = _csv(tmp_path, "no_current.csv", pwm=u * 100, speed=1.0 + y)  # within the DBC's speed range
    out = tmp_path / "m.json"
    assert main(["identify", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs signals" in err and not out.exists()
    assert main(["identify", str(DATASET / "openloop.csv"), "-o", str(out)]) == 2  # no setpoint: no controller
    assert "loop 'controller' needs signals" in capsys.readouterr().err and not out.exists()


def test_pe_order_check():
    u = np.tile([0.0, 1.0], 500)  # alternates: exciting of order 2 only
    with pytest.raises(NumericalError, match="not persistently exciting of order"):
        require_usable("x", "u", u, "y", np.random.default_rng(0).normal(size=1000), 4, order=3)


def test_attack_in_the_training_log_is_flagged(tmp_path, system):
    """Secure model identification: a sensor bias in the middle of an open-loop log."""
    base = scenario("openloop", 240.0)
    attacked = with_extra(base, attacks=(Attack("sensor_output", "speed", 120.0, 180.0, 0.10),))
    path = tmp_path / "poisoned.csv"
    write_outputs(simulate(system, attacked, 240.0, 11), [path])
    clean = tmp_path / "clean.csv"
    write_outputs(simulate(system, base, 240.0, 11), [clean])
    nominal = DATASET / "nominal.csv"
    poisoned = identify(system, [path, nominal])
    assert any("disagree with the rest" in w for w in poisoned.warnings)
    assert not any("disagree" in w for w in identify(system, [clean, nominal]).warnings)
    flagged = poisoned.loops["speed"].report["integrity"]["flagged_chunks"]
    assert flagged and all(f["t"][1] > 120.0 for f in flagged)


def test_real_dc_motor_first_order_fit():
    path = real_data("dc-motor-stm32", "random_input_rsp.csv")
    result = identify(load_system("stm32_motor"), [path])
    speed = result.loops["speed"].report
    assert speed["structure"] == {"nb": 1, "nf": 1, "nk": 1}
    assert speed["fit_percent_whole_logs"] >= 88.0
    assert max(speed["poles"]) == pytest.approx(0.84, abs=0.01)


def test_subspace_recovers_a_mimo_system():
    import control

    from toolchain.ident.subspace import moesp

    rng = np.random.default_rng(0)
    A = np.array([[0.95, 0.1, 0.0], [0.0, 0.8, 0.0], [0.0, 0.0, 0.6]])
    B = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    n = 20_000
    u = np.repeat(rng.standard_normal((n // 4, 2)), 4, axis=0)
    y = control.forced_response(control.ss(A, B, C, np.zeros((2, 2)), 1), U=u.T).outputs.T
    y = y + 0.05 * rng.standard_normal(y.shape) + np.array([3.0, -1.0])
    model = moesp([(u[: n // 2], y[: n // 2]), (u[n // 2:], y[n // 2:])])
    assert model.A.shape == (3, 3)  # order found from the singular values
    np.testing.assert_allclose(np.sort(model.poles().real), [0.6, 0.8, 0.95], atol=0.01)
    true_gain = C @ np.linalg.solve(np.eye(3) - A, B)
    np.testing.assert_allclose(model.dc_gain(), true_gain, rtol=0.02, atol=0.05)
    np.testing.assert_allclose(model.offset, [3.0, -1.0], atol=0.1)


def test_subspace_method_through_identify_gives_the_second_order_current_model(system):
    result = identify(system, [DATASET / "openloop.csv", DATASET / "nominal.csv"], IdentifyOptions(method="subspace"))
    current = result.loops["current"]
    assert current.model.n_states == 2 and current.method == "moesp"
    np.testing.assert_allclose(sorted(np.real(current.report["poles"])), [0.69, 0.905], atol=0.015)


def test_detrend_removes_a_sensor_drift_and_reports_it(tmp_path, system):
    table = pd.read_csv(DATASET / "openloop.csv")
    table["speed"] = table["speed"] + 0.05 * table["t"]  # 30 rpm of drift over 10 minutes
    drifting = tmp_path / "drift.csv"
    table.to_csv(drifting, index=False)
    logs = [drifting, DATASET / "nominal.csv"]
    plain, fixed = identify(system, logs), identify(system, logs, IdentifyOptions(detrend=True))
    gain = 1.0556
    assert abs(fixed.loops["speed"].report["dc_gain"] / gain - 1) < 0.01
    assert abs(fixed.loops["speed"].report["dc_gain"] / gain - 1) < abs(plain.loops["speed"].report["dc_gain"] / gain - 1)
    assert fixed.trends[str(drifting)]["speed"] == pytest.approx(0.05, rel=0.2)


def test_an_open_loop_log_with_an_idle_setpoint_column_is_taken_as_open_loop(tmp_path, capsys):
    """An open-loop bench log carrying a constant setpoint column beside a closed-loop log: the
    decision was "the log has the setpoint column", so the controller's law was fitted on samples
    where no controller ran (a PI came out as Kp 0.70, Ki 0.19). It is decided from the data now."""
    root = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor"
    bench = pd.read_csv(root / "openloop.csv")
    bench.insert(1, "setpoint", 0.0)  # the supervisor idles while the bench drives the PWM
    bench_path = tmp_path / "bench.csv"
    bench.to_csv(bench_path, index=False)
    out = tmp_path / "model.json"
    assert main(["identify", str(bench_path), str(root / "nominal.csv"), "-o", str(out)]) == 0
    report = capsys.readouterr().out
    assert "bench.csv: open loop despite its setpoint column" in report
    assert "nominal.csv: closed loop" in report
    data = json.loads(out.read_text())
    pid = data["validation"]["controller"]["pid"]
    assert pid["Kp"] == pytest.approx(2.5, rel=0.02) and pid["Ki"] == pytest.approx(15.5, rel=0.02)
    assert data["models"]["speed"]["method"] != "iv-setpoint"  # the open-loop log is used alone, by OE
    # the user's word over the data's: nominal.csv said open loop leaves no log for the controller
    assert main(["identify", str(bench_path), "--open-loop", str(root / "nominal.csv"), "-o", str(tmp_path / "f.json")]) == 2
    assert "open loop, as given on the command line" in capsys.readouterr().err


def test_only_open_loop_logs_leave_the_controller_unidentified_saying_why(tmp_path, capsys):
    root = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor"
    bench = pd.read_csv(root / "openloop.csv")
    bench.insert(1, "setpoint", 0.0)
    bench_path = tmp_path / "bench.csv"
    bench.to_csv(bench_path, index=False)
    assert main(["identify", str(bench_path), "-o", str(tmp_path / "model.json")]) == 2
    err = capsys.readouterr().err
    assert "loop 'controller': no closed-loop log" in err and "open loop despite its setpoint column" in err


def test_a_log_that_switches_from_bench_excitation_to_the_controller_is_split_by_mode(tmp_path, capsys):
    """60 s of the bench driving the PWM (setpoint idle at 0), then the controller for 120 s, in
    one file: each stretch is judged on its own, the law fitted on the controller's only."""
    root = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor"
    columns = ["t", "setpoint", "speed", "pwm", "current"]
    bench = pd.read_csv(root / "openloop.csv").head(1200)
    bench.insert(1, "setpoint", 0.0)
    closed = pd.read_csv(root / "nominal.csv")[columns].copy()
    closed["t"] = closed["t"] + 60.0
    mixed = pd.concat([bench[columns], closed], ignore_index=True)
    mixed["t"] = (np.arange(len(mixed)) * 0.05).round(9)
    path = tmp_path / "mixed.csv"
    mixed.to_csv(path, index=False)
    out = tmp_path / "model.json"
    assert main(["identify", str(path), "-o", str(out)]) == 0
    report = capsys.readouterr().out
    assert "samples 0-1199: open loop despite its setpoint column" in report, report
    assert "samples 1200-" in report and "closed loop: the tracking error explains" in report
    pid = json.loads(out.read_text())["validation"]["controller"]["pid"]
    assert pid["Kp"] == pytest.approx(2.5, rel=0.02) and pid["Ki"] == pytest.approx(15.5, rel=0.02)
