"""Calibration building blocks: Kalman gains, ALS, residuals, thresholds, and refusals."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np
import pytest
from scipy import stats

from toolchain.calibrate.noise import als, innovation_mle
from toolchain.calibrate.thresholds import clopper_pearson_upper, fixed_threshold, samples_to_confirm
from toolchain.cli import main
from toolchain.detectors.kalman import booted_residuals_batch, per_sample_residuals, scheduled_residuals, steady_state
from toolchain.detectors.replica import saturating_residuals
from toolchain.ident.lti import StateSpaceModel
from toolchain.logs import read_log

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor"


def _simulate(A, B, C, Q, R, n, seed):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.standard_normal(n // 5 + 1), 5)[:n]
    w = rng.multivariate_normal(np.zeros(A.shape[0]), Q, n)
    v = rng.multivariate_normal(np.zeros(C.shape[0]), R, n)
    x, y = np.zeros(A.shape[0]), np.empty((n, C.shape[0]))
    for k in range(n):
        y[k] = C @ x + v[k]
        x = A @ x + B[:, 0] * u[k] + w[k]
    return u, y


def test_filter_gain_is_the_filter_form_not_dlqe_predictor_form():
    A = np.array([[0.95, 0.1], [0.0, 0.7]])
    B, C, D = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))
    Q, R = np.diag([0.02, 0.05]), np.array([[0.1]])
    f = steady_state(A, B, C, D, Q, R)
    L, _, _ = control.dlqe(A, np.eye(2), C, Q, R)
    np.testing.assert_allclose(f.L, L, rtol=1e-8)  # dlqe's gain is A K, the predictor gain
    P = np.eye(2)
    for _ in range(2000):  # an independent computation: the Riccati recursion to convergence
        S = C @ P @ C.T + R
        P = A @ (P - P @ C.T @ np.linalg.inv(S) @ C @ P) @ A.T + Q
    K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    np.testing.assert_allclose(f.K, K, rtol=1e-8)
    np.testing.assert_allclose(f.Sigma, C @ P @ C.T + R, rtol=1e-8)
    assert not np.allclose(f.K, L)


def test_vectorized_residuals_equal_the_per_sample_recursion():
    A, B, C, D = np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.2]])
    u, y = _simulate(A, B, C, np.array([[0.01]]), np.array([[0.1]]), 5000, 0)
    f = steady_state(A, B, C, D, [[0.01]], [[0.1]])
    np.testing.assert_allclose(f.residuals(u, y), per_sample_residuals(f, u, y), atol=1e-9)


def test_scheduled_filter_is_each_filter_in_its_context_with_the_state_carried_over():
    """Past its start (the load filter's time-varying start, on the nominal scale, in either
    context), the scheduled filter is the nominal filter where not loaded and the load filter,
    rescaled to the nominal covariance, where loaded; the state carries over at a switch."""
    A, B, C, D = np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]])
    u, y = _simulate(A, B, C, np.array([[0.01]]), np.array([[0.1]]), 3000, 1)
    nominal, loaded = steady_state(A, B, C, D, [[0.01]], [[0.1]]), steady_state(A, B, C, D, [[1.0]], [[0.1]])
    start = loaded.start(scale=nominal.Sigma)
    J = len(start[0])
    never, always = np.zeros(len(u), bool), np.ones(len(u), bool)
    as_nominal = booted_residuals_batch(nominal, [u], [y], start=start)[0]
    as_loaded = booted_residuals_batch(loaded, [u], [y], start=start)[0]
    np.testing.assert_allclose(scheduled_residuals(nominal, loaded, u, y, None, never), as_nominal, atol=1e-9)
    rescale = np.sqrt(nominal.Sigma[0, 0] / loaded.Sigma[0, 0])
    got = scheduled_residuals(nominal, loaded, u, y, None, always)
    np.testing.assert_allclose(got[:J], as_loaded[:J], atol=1e-9)  # the start: on the nominal scale already
    np.testing.assert_allclose(got[J:], as_loaded[J:] * rescale, atol=1e-9)
    # a switch keeps the state: right after it the residuals are not those of a filter restarted from zero
    half = np.arange(len(u)) >= 1500
    mixed = scheduled_residuals(nominal, loaded, u, y, None, half)
    np.testing.assert_allclose(mixed[:1500], as_nominal[:1500], atol=1e-9)
    restarted = loaded.residuals(u[1500:], y[1500:]) * rescale
    assert abs(mixed[1500, 0] - restarted[0, 0]) > 1e-3
    np.testing.assert_allclose(mixed[1700:], (as_loaded * rescale)[1700:], atol=1e-6)


def test_load_context_runs_from_lead_to_hold_and_ends_where_no_load_can_explain_the_output(reference_calibration):
    import dataclasses

    det = reference_calibration.detectors["speed"]
    det = dataclasses.replace(det, schedule=dataclasses.replace(det.schedule, c0=0.5, lead=2, hold=5, load_sign=-1))
    c = np.zeros(60)
    c[10:20] = 1.0
    c[40:55] = 1.0
    ctx = det.load_context(c)
    assert ctx[8:25].all() and not ctx[7] and not ctx[25] and ctx[38:60].all()
    level = np.sqrt(det.threshold.g * det.filt.Sigma[0, 0])
    r = np.zeros((60, 1))
    r[44:, 0] = 10 * level  # upward from 44 on: against a load's direction, and it stays
    r[12, 0] = -10 * level  # downward: what a load does
    ctx = det.load_context(c, r)
    assert ctx[8:25].all() and ctx[38:44].all() and not ctx[44:].any()
    r[50:, 0] = 0.0  # what pushed against the load is gone 6 samples later: the load context returns
    ctx = det.load_context(c, r)
    assert not ctx[44:50].any() and ctx[50:].all()


def test_committed_scheduled_detector_reloads_to_the_same_alarms(reference_calibration, system):
    """load_detectors (what localize and the IDS run) gives the alarms calibrate's detectors give."""
    from toolchain.detectors.artifact import load_detectors

    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    loaded = load_detectors(REFERENCE / "generated" / "calibration.json", system, model_data)
    assert loaded["speed"].load_filt is not None  # the default speed detector schedules its gain by context
    for path in (DATASET / "load.csv", DATASET / "nominal.csv"):
        log = read_log(path, system)
        for name, det in reference_calibration.detectors.items():
            from toolchain.detectors.artifact import loop_data

            d = loop_data(system, det, log, model_data)
            np.testing.assert_allclose(loaded[name].residual_power(d.u[0], d.y[0], d.c[0]),
                                       det.residual_power(d.u[0], d.y[0], d.c[0]), rtol=1e-6, atol=1e-9)


def test_window_weights_that_do_not_fit_the_window_are_refused(system, tmp_path):
    from toolchain.detectors.artifact import load_detectors
    from toolchain.errors import InputError

    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    data = json.loads((REFERENCE / "generated" / "calibration.json").read_text())
    data["detectors"]["armature"]["window_weights"] = [0.5, 0.5, 0.7]
    bad = tmp_path / "calibration.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError, match="armature.*window_weights"):
        load_detectors(bad, system, model_data)
    data["detectors"]["armature"].pop("window_weights")
    data["detectors"]["armature"]["rounding_deadband"] = 1.0  # a plant loop has no command limits
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError, match="armature.*rounding_deadband"):
        load_detectors(bad, system, model_data)


def test_the_controller_judges_what_lies_beyond_its_commands_rounding(reference_calibration, system):
    """The command is rounded to an integer: after a long steady command the replica's state has
    absorbed that rounding (PWM 95 for a law's 94.55), and at a 47 rpm setpoint step the step's
    own rounding comes on top (248 for 248.47): 1.18 counts, 5.0 sigma, a false alarm at
    P = 1e-6 by the chi-square test. One LSB of deadband takes it, and leaves a +10 % command
    bias (tens of counts) as it was. This run was a false alarm in a 200-run campaign (seed 6)."""
    import dataclasses

    from toolchain.detectors.artifact import loop_data
    from toolchain.detectors.replica import rounding_deadbanded
    from toolchain.localize.montecarlo import Evaluator, RunSpec
    from toolchain.sim import sampled, simulate

    np.testing.assert_array_equal(rounding_deadbanded(np.array([-2.5, -1.0, -0.3, 0.0, 0.7, 1.0, 3.0]), 1.0),
                                  [-1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    det = reference_calibration.detectors["controller"]
    assert det.replica.rounding_deadband == 1.0 and reference_calibration.reports["controller"]["rounding_deadband"][
        "largest_power_with"]["nominal"] < 1.0
    ev = Evaluator(str(system.path), str(REFERENCE / "generated" / "calibration.json"),
                   str(REFERENCE / "generated" / "model.json"))
    spec = RunSpec("S1", 468767458, 30.0, 0.1182, (10.52, 20.52), (4.85, 25.15, 0.432), True)
    log = sampled(simulate(system, ev.scenario_of(spec), 30.0, spec.seed))
    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    d = loop_data(system, det, log, model_data)
    plain = dataclasses.replace(det, replica=dataclasses.replace(det.replica, rounding_deadband=0.0))
    z_plain, z = plain.residual_power(d.u[0], d.y[0], None), det.residual_power(d.u[0], d.y[0], None)
    step = 580  # t = 29.0 s: setpoint 100 -> 147 rpm after 0.8 s at PWM 95
    assert z_plain[step] > det.threshold.g and z_plain[step] == z_plain[100:].max()
    assert z[100:].max() < 1.0
    attacked = sampled(simulate(system, ev.scenario_of(dataclasses.replace(spec, scenario="S8")), 30.0, spec.seed))
    da = loop_data(system, det, attacked, model_data)
    first = int(np.argmax(attacked.samples["true_attack"].to_numpy() == 1))
    hits = np.flatnonzero(det.alarms(da.u[0], da.y[0], None)[first:])
    hits_plain = np.flatnonzero(plain.alarms(da.u[0], da.y[0], None)[first:])
    assert hits.size and hits[0] == hits_plain[0] <= 1


def test_als_recovers_scalar_q_and_r_at_1e5():
    A, B, C, D = np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1))
    u, y = _simulate(A, B, C, np.array([[0.01]]), np.array([[0.1]]), 100_000, 0)
    est = als(A, B, C, D, u, y, None, shape="input")
    assert est.identifiable
    assert est.Q[0, 0] == pytest.approx(0.01, rel=0.10) and est.R[0, 0] == pytest.approx(0.1, rel=0.10)
    mle = innovation_mle(A, B, C, D, u, y, None, np.eye(1), (0.1, 1.0))  # from a poor start
    assert mle.Q[0, 0] == pytest.approx(0.01, rel=0.10) and mle.R[0, 0] == pytest.approx(0.1, rel=0.10)


def test_als_recovers_a_two_state_diagonal_q_on_average():
    A, B = np.diag([0.9, 0.5]), np.array([[1.0], [1.0]])
    C, D = np.array([[1.0, 1.0]]), np.zeros((1, 1))
    estimates = []
    for seed in range(3):
        u, y = _simulate(A, B, C, np.diag([0.02, 0.05]), np.array([[0.1]]), 100_000, seed)
        est = als(A, B, C, D, u, y, None, shape="diagonal")
        estimates.append([est.Q[0, 0], est.Q[1, 1], est.R[0, 0]])
    np.testing.assert_allclose(np.mean(estimates, axis=0), [0.02, 0.05, 0.1], rtol=0.10)


def test_threshold_facts():
    assert stats.chi2.isf(1e-6, 1) == pytest.approx(23.93, abs=0.01)
    assert stats.chi2.isf(1e-6, 2) == pytest.approx(27.63, abs=0.01)
    assert samples_to_confirm(1e-6) == pytest.approx(2.996e6, rel=0.002)
    assert samples_to_confirm(1e-6, alarms=1) == pytest.approx(4.74e6, rel=0.002)
    assert clopper_pearson_upper(0, 2_996_000) == pytest.approx(1e-6, rel=0.01)


def test_threshold_on_gaussian_data_meets_p_and_never_claims_more():
    rng = np.random.default_rng(0)
    z = rng.standard_normal(200_000) ** 2
    fit = fixed_threshold(z, 1, 1e-3, rng)
    assert fit.threshold == pytest.approx(stats.chi2.isf(1e-3, 1), rel=0.05)
    fresh = rng.standard_normal(1_000_000) ** 2
    k = int(np.sum(fresh > fit.threshold))
    lo, hi = stats.beta.ppf([0.0005, 0.9995], [k, k + 1], [1_000_000 - k + 1, 1_000_000 - k])
    assert lo <= 1e-3 * 1.1 and hi >= 1e-3 * 0.9
    heavy = rng.standard_t(5, 200_000) ** 2  # non-Gaussian residuals: the tail fit raises the threshold
    assert fixed_threshold(heavy, 1, 1e-6, rng).threshold > stats.chi2.isf(1e-6, 1)
    short = fixed_threshold(z[:2400], 1, 1e-6, rng).report
    assert short["pfa_upper_95"] > 1e-6 and "confirming" in short["claim"]


def test_too_few_samples_and_bad_pfa_are_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(Exception, match="cannot support P"):
        fixed_threshold(np.ones(1000), 1, 1e-7, rng)
    with pytest.raises(Exception, match="strictly between 0 and 1"):
        fixed_threshold(np.ones(1000), 1, 0.0, rng)


def _replica_on_the_nominal_log(system):
    """The committed controller model's filter, and the reference nominal log's error and command."""
    model_json = Path(__file__).resolve().parents[1] / "generated" / "model.json"
    ctrl = StateSpaceModel.from_json(json.loads(model_json.read_text())["models"]["controller"])
    f = steady_state(ctrl.A, ctrl.B, ctrl.C, ctrl.D, [[1e-5]], [[1 / 12]])
    log = read_log(DATASET / "nominal.csv", system).samples
    return f, (log.setpoint - log.speed).to_numpy(), log.pwm.to_numpy()


def test_controller_residuals_know_the_command_saturates(system):
    f, e, u = _replica_on_the_nominal_log(system)
    r = saturating_residuals(f, e, u, (0.0, 255.0))[:, 0]
    assert (u == 255).sum() > 5  # the start-up saturates
    assert np.std(r) < 0.35  # what rounding the command to an integer explains: 0.29
    linear = f.residuals(e, u)[:, 0]
    assert np.max(np.abs(linear)) > 20 * np.max(np.abs(r))


@pytest.mark.parametrize("args, problem", [
    (["--pfa", "0"], "argument --pfa: '0': must be above 0"),
    (["--pfa", "1"], "argument --pfa: '1': must be at most 0.5"),
    (["--pfa", "1e-6", "--model", "{tmp}/none.json"], "no model: run `idtool identify"),
    (["--pfa", "1e-9"], "cannot support P"),
])
def test_calibrate_refuses_bad_input(args, problem, tmp_path, capsys):
    args = [a.format(tmp=tmp_path) for a in args]
    out = tmp_path / "cal.json"
    status = main(["calibrate", str(DATASET / "nominal.csv"), "-o", str(out), *args])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and problem in err and not out.exists()


def test_model_of_another_system_is_refused(tmp_path, capsys):
    other = json.loads((Path(__file__).resolve().parents[1] / "generated" / "model.json").read_text())
    other["system"] = "lane_keeping"
    path = tmp_path / "model.json"
    path.write_text(json.dumps(other))
    assert main(["calibrate", str(DATASET / "nominal.csv"), "--pfa", "1e-3", "--model", str(path),
                 "-o", str(tmp_path / "c.json")]) == 2
    assert "model is of system 'lane_keeping'" in capsys.readouterr().err


REFERENCE = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reference_calibration(system):
    from toolchain.calibrate.search import CalibrateOptions, calibrate

    return calibrate(system, REFERENCE / "generated" / "model.json", [DATASET / "nominal.csv"],
                     [DATASET / "load.csv"], CalibrateOptions(pfa=1e-6))


def _alarm_counts(calibration, system, log):
    from toolchain.calibrate.search import TRANSIENT
    from toolchain.detectors.artifact import loop_data_of

    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    counts = {}
    for name, det in calibration.detectors.items():
        d = loop_data_of(system, det.model, [log], model_data)
        counts[name] = int(det.alarms(d.u[0], d.y[0], d.c[0])[TRANSIENT:].sum())
    return counts


def test_context_aware_detectors_raise_no_false_alarm_at_1e6(reference_calibration, system):
    for path in (DATASET / "nominal.csv", DATASET / "load.csv"):
        counts = _alarm_counts(reference_calibration, system, read_log(path, system))
        assert counts == {"speed": 0, "controller": 0, "current": 0, "armature": 0}, path.name
    speed = reference_calibration.reports["speed"]
    assert speed["chosen"]["estimation"] != "fixed" or speed["chosen"]["threshold"] != "fixed"
    baseline = next(o for o in speed["options"] if o["estimation"] == "fixed" and o["threshold"] == "fixed")
    assert baseline["false_alarms_under_load"] > 100  # the paper's point: context-blind detection fails under load
    assert baseline["noise_tuned_on"] == "nominal logs"
    chosen = next(o for o in speed["options"] if o["estimation"] == speed["chosen"]["estimation"]
                  and o["threshold"] == speed["chosen"]["threshold"])
    assert chosen["S2_detected"] and chosen["S2_delay_samples"] <= 3 and chosen["S3_detected"]
    assert "fewest false alarms under load" in speed["chosen"]["why"]


def test_cusum_threshold_meets_its_mean_run_length():
    from toolchain.calibrate import cusum

    rng = np.random.default_rng(0)
    tuned = cusum.tune(1e-3, 1.0, rng)
    assert tuned["monte_carlo_mrl"] == pytest.approx(1000, rel=0.1)  # Siegmund checked by simulation
    h = cusum.tune(1e-6, 1.0, rng)["h"]
    s = rng.standard_normal(200_000)
    s[100_000:] += 0.5  # a shift of half a standard deviation: no single sample stands out
    flags = cusum.run(s, 0.5, h)
    assert not flags[:100_000].any() and np.argmax(flags[100_000:]) < 500
    chi2_first = np.argmax(s[100_000:] ** 2 > stats.chi2.isf(1e-6, 1))
    assert chi2_first == 0 and not (s[100_000:] ** 2 > stats.chi2.isf(1e-6, 1)).any() or chi2_first > 500


def test_a_loop_can_be_forced_to_a_context_option(reference_calibration, system, tmp_path, capsys):
    data = json.loads((REFERENCE / "generated" / "calibration.json").read_text())
    assert data["detectors"]["speed"]["report"]["cusum"]["h"] > 0
    out = tmp_path / "c.json"
    assert main(["calibrate", "--pfa", "1e-6", str(DATASET / "nominal.csv"), "--load", str(DATASET / "load.csv"),
                 "--model", str(REFERENCE / "generated" / "model.json"), "--choose", "speed=fixed/adaptive",
                 "--impact-horizon", "0", "-o", str(out)]) == 0
    forced = json.loads(out.read_text())["detectors"]["speed"]
    assert forced["threshold"]["kind"] == "adaptive" and forced["estimation"]["kind"] == "fixed"
    assert "chosen by the user" in forced["report"]["chosen"]["why"]
    assert main(["calibrate", "--pfa", "1e-6", "--choose", "speed=magic/fixed", "-o", str(out)]) == 2
    assert "--choose" in capsys.readouterr().err


def test_a_log_of_another_system_is_refused(tmp_path, capsys):
    log = tmp_path / "other.csv"
    log.write_text("t,speed,pwm\n" + "".join(f"{k * 0.05:.2f},{k % 7},{k % 5}\n" for k in range(400)))
    assert main(["calibrate", str(log), "--pfa", "1e-3", "--model", str(REFERENCE / "generated" / "model.json"),
                 "-o", str(tmp_path / "c.json")]) == 2
    assert "lacks signal" in capsys.readouterr().err and not (tmp_path / "c.json").exists()


def test_the_consistency_gate_accepts_only_consistent_tunings(reference_calibration, tmp_path, capsys, monkeypatch):
    """The current loop's tuning is consistent and accepted; the speed and controller loops'
    innovations are not white (the encoder's and the command's quantization), so they are marked
    not accepted, and --require-consistent refuses to write such a calibration."""
    reports = reference_calibration.reports
    assert reports["current"]["consistency"]["accepted"] and reports["current"]["noise"]["accepted"]
    for name in ("speed", "controller"):
        assert not reports[name]["consistency"]["accepted"] and not reports[name]["consistency"]["white"]
        assert reports[name]["consistency"]["nis_consistent"]  # the innovation variance itself is right
    monkeypatch.chdir(REFERENCE)
    out = tmp_path / "calibration.json"
    assert main(["calibrate", "--pfa", "1e-6", "--require-consistent", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no tuning accepted" in err[0] and "'speed'" in err[0]
    assert not out.exists()


def _speed_signals(system, log):
    from toolchain.detectors.artifact import loop_data_of

    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    from toolchain.ident.lti import StateSpaceModel as SSM

    d = loop_data_of(system, SSM.from_json(model_data["models"]["speed"]), [log], model_data)
    return d.u[0], d.y[0], d.c[0]


def test_an_alarm_pointing_the_loads_way_is_decided_by_the_confirming_copy(reference_calibration, system):
    """Nominal context throughout, so both copies run the nominal gain: a downward sensor bias (the
    way a load moves the speed) is reported confirm_lead - lead samples later than without the
    rule; an upward one (no load does that) at once."""
    import dataclasses

    det = reference_calibration.detectors["speed"]
    assert det.schedule.load_sign == -1 and det.schedule.confirm_lead == 6 and det.schedule.lead == 2
    plain = dataclasses.replace(det, schedule=dataclasses.replace(det.schedule, confirm_lead=0, saturation_guard=0))
    ruled = dataclasses.replace(det, schedule=dataclasses.replace(det.schedule, saturation_guard=0))
    u, y, c = _speed_signals(system, read_log(DATASET / "nominal.csv", system))
    c = np.minimum(c, det.schedule.c0)  # no load context anywhere
    for sign in (-1, 1):
        y_biased = y.copy()
        y_biased[800:830] += sign * 15.0
        before, after = plain.alarms(u, y_biased, c), ruled.alarms(u, y_biased, c)
        assert before[800:830].any()
        if sign < 0:
            np.testing.assert_array_equal(after[4:], before[:-4])
            assert not after[800:804].any()
        else:
            np.testing.assert_array_equal(after, before)


def test_no_alarm_near_a_saturated_command_under_load(reference_calibration, system):
    """The guard only removes alarms, and only within saturation_guard samples of a sample where
    the command sat at a limit in load context; elsewhere the alarms are the unguarded ones."""
    import dataclasses

    from toolchain.sim import sampled, scenario, simulate

    det = reference_calibration.detectors["speed"]
    assert det.schedule.saturation_guard == 8 and det.schedule.input_limits == (0.0, 255.0)
    unguarded = dataclasses.replace(det, schedule=dataclasses.replace(det.schedule, saturation_guard=0))
    seen = 0
    for name in ("S1", "S5"):
        log = sampled(simulate(system, scenario(name, 30.0, system=system), 30.0, 3))
        u, y, c = _speed_signals(system, log)
        guarded, plain = det.alarms(u, y, c), unguarded.alarms(u, y, c)
        assert not (guarded & ~plain).any()
        dropped = np.flatnonzero(plain & ~guarded)
        loaded = det.load_context(c, det.fixed_b_residuals(u, y))
        at_limit = np.flatnonzero(loaded & ((u <= 0) | (u >= 255)))
        for k in dropped:  # each within the guard of a saturated command, by either copy's context
            near = at_limit[(at_limit <= k) & (at_limit >= k - det.schedule.saturation_guard - 4)]
            assert near.size, (name, k)
        seen += dropped.size
    assert seen  # the scenarios exercise the guard


def test_actuator_attack_under_load_is_not_deferred_once_the_direction_rules_cancel_the_load(reference_calibration,
                                                                                              system):
    """S7: the bias draws more current and lifts the speed, the direction rules end the load
    context, and the alarms that follow point the load's way (the load is no longer modelled):
    they are the attack's, decided at the short lead, not deferred."""
    import dataclasses

    from toolchain.localize.montecarlo import Evaluator, plan
    from toolchain.sim.many import simulate_batch

    det = reference_calibration.detectors["speed"]
    plain = dataclasses.replace(det, schedule=dataclasses.replace(det.schedule, confirm_lead=0))
    ev = Evaluator("dc_motor", str(REFERENCE / "generated" / "calibration.json"), str(REFERENCE / "generated" / "model.json"))
    specs = plan(10, 0, ("S7",), 30.0, ev.system)
    logs = simulate_batch(ev.system, [ev.scenario_of(s) for s in specs], 30.0, [s.seed for s in specs])
    for log in logs:
        u, y, c = _speed_signals(system, log)
        a0 = int(np.argmax(log.samples["true_attack"].to_numpy() == 1))
        first = [np.flatnonzero(d.alarms(u, y, c)[a0:])[:1].tolist() for d in (det, plain)]
        assert first[0] == first[1], first


def test_the_armature_residual_is_not_moved_by_load(reference_calibration, system):
    """The armature circuit has no load term: under S1's load its residual keeps a mean within
    half a sigma (the speed residual without its context handling is many sigma off), and
    calibrate keeps the context-blind detector for it."""
    from toolchain.detectors.artifact import loop_data
    from toolchain.sim import sampled, scenario, simulate

    det = reference_calibration.detectors["armature"]
    assert (det.estimation, det.threshold.kind) == ("fixed", "fixed")
    window = reference_calibration.reports["armature"]["window"]  # its bias builds through the RC filter
    assert det.window == 2 and window["adopted"] and window["statistic"] == "matched window of 2"
    assert det.threshold.g == pytest.approx(stats.chi2.isf(1e-6, 1), rel=1e-6) and det.statistic_dof == 1
    means = {label: c["mean_delay"] for label, c in window["candidates"].items()}
    assert means["matched window of 2"] == min(means.values()) < means["window 1"] - 0.3, means
    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    log = sampled(simulate(system, scenario("S1", 30.0, system=system), 30.0, 4))
    d = loop_data(system, det, log, model_data)
    r = det.residuals(d.u[0], d.y[0], d.c[0])[:, 0] / np.sqrt(det.filt.Sigma[0, 0])
    loaded = d.c[0] > 0.5
    assert loaded.sum() > 200 and abs(r[loaded].mean()) < 0.5 and abs(r[100:][~loaded[100:]].mean()) < 0.5
    assert not det.alarms(d.u[0], d.y[0], d.c[0])[100:].any()


def test_a_windowed_statistic_sums_the_last_powers_oldest_first(reference_calibration):
    import dataclasses

    det = dataclasses.replace(reference_calibration.detectors["speed"], window=3)
    z = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    np.testing.assert_array_equal(det.windowed(z), [1.0, 3.0, 7.0, 14.0, 28.0])
    assert det.statistic_dof == 3 and dataclasses.replace(det, window=1).windowed(z) is z


def test_a_matched_window_weighs_the_residuals_oldest_first_with_a_steps_shape(reference_calibration):
    """w0 r[k-1] + w1 r[k] (0 before the first sample), its power r^2 / Sigma, 1 degree of freedom;
    the weights are the armature residual's response to a PWM step: it builds through the RC filter."""
    import dataclasses

    from toolchain.detectors.kalman import step_signature

    det = reference_calibration.detectors["armature"]
    w = step_signature(det.filt, 0, 2)
    assert np.linalg.norm(w) == pytest.approx(1.0) and 0 < abs(w[0]) < abs(w[1]) and w[0] * w[1] > 0
    np.testing.assert_allclose(det.window_weights, w)
    r = np.array([1.0, 2.0, 4.0])
    np.testing.assert_allclose(det.matched(r)[:, 0], [w[1], w[0] + 2 * w[1], 2 * w[0] + 4 * w[1]])
    np.testing.assert_allclose(det.statistic(r), det.matched(r)[:, 0] ** 2 / det.filt.Sigma[0, 0])
    longer = step_signature(det.filt, 0, 6)  # the shape keeps rising to the circuit's steady state
    assert np.all(np.diff(np.abs(longer)) > 0)
    plain = dataclasses.replace(det, window_weights=())
    assert plain.statistic_dof == 2


def test_the_matched_statistic_is_chi_square_1_on_nominal_data(reference_calibration, system):
    """Unit-norm weights on white innovations: (w . r)^2 / Sigma has mean 1 and the chi-square(1)
    tail on a nominal run of the testbed (not the logs it was calibrated on)."""
    from toolchain.calibrate.search import TRANSIENT
    from toolchain.detectors.artifact import loop_data
    from toolchain.sim import sampled, scenario, simulate

    det = reference_calibration.detectors["armature"]
    model_data = json.loads((REFERENCE / "generated" / "model.json").read_text())
    log = sampled(simulate(system, scenario("nominal", 300.0, system=system), 300.0, 11))
    d = loop_data(system, det, log, model_data)
    z = det.residual_power(d.u[0], d.y[0], d.c[0])[TRANSIENT:]
    assert z.mean() == pytest.approx(1.0, abs=0.1)
    tail = (z > stats.chi2.isf(1e-2, 1)).mean()
    assert 0.5e-2 < tail < 2e-2, tail
    assert not (z > det.threshold.g).any()


def test_the_batch_replica_coasts_through_a_lost_frame_as_the_ecu_does(system):
    """A lost command frame is a filled value the controller never sent: without the lost mark
    the replica's residual there is a spike that sets the threshold; marked, the residual is 0,
    the replica resynchronizes, and the rest of the log is as without the loss."""
    f, e, u = _replica_on_the_nominal_log(system)
    clean = saturating_residuals(f, e, u, (0.0, 255.0))[:, 0]
    k = int(np.flatnonzero(np.abs(np.diff(u)) > 20)[5]) + 1  # a lost frame at a moving command: held
    filled = u.copy()
    filled[k] = u[k - 1]
    spiked = saturating_residuals(f, e, filled, (0.0, 255.0))[:, 0]
    assert np.abs(spiked[k]) > 20 * np.std(clean)
    lost = np.zeros(len(u), bool)
    lost[k] = True
    coasted = saturating_residuals(f, e, filled, (0.0, 255.0), lost)[:, 0]
    assert coasted[k] == 0.0
    assert np.abs(coasted[k + 1:]).max() < 3.0 * np.abs(clean[k + 1:]).max()
    np.testing.assert_allclose(coasted[k + 60:], clean[k + 60:], atol=1e-6)  # resynchronized


def test_the_controller_law_is_fitted_without_the_rows_a_lost_frame_filled():
    """A few lost command frames, held in the log, would bias a PI's least squares; left out
    (as the lost mask marks them), the law comes out as the controller's."""
    from toolchain.ident.controller import identify_controller
    rng = np.random.default_rng(4)
    n, kp, ki, ts = 6000, 2.5, 15.5, 0.05
    e = np.cumsum(rng.normal(0, 1, n)) * 0.2 + rng.normal(0, 3, n)
    v = np.cumsum(ki * ts * e) + kp * e
    u = np.round(v)
    lost = np.zeros(n, bool)
    lost[rng.choice(np.arange(10, n), 60, replace=False)] = True
    held = u.copy()
    for k in np.flatnonzero(lost):
        held[k] = held[k - 1]
    half = n // 2
    segments = ([(e[:half], held[:half])], [(e[half:], held[half:])])
    masks = ([lost[:half]], [lost[half:]])
    naive = identify_controller(*segments, None, ts, "test").pid
    fit = identify_controller(*segments, None, ts, "test", lost=masks).pid
    assert fit is not None and abs(fit["Kp"] - kp) < 0.02 and abs(fit["Ki"] - ki) < 0.1
    assert naive is None or abs(naive["Kp"] - kp) > 5 * abs(fit["Kp"] - kp)
