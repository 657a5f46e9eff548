"""The paper's second system, automated lane keeping, through the same pipeline.

Fig. 6 and Fig. 7 of the paper are checked on the physics here and on the detectors in
test_lane_keeping_pipeline.py; identification and calibration of the 4-state MIMO plant, the LQG
controller (D != 0) and the steering-torque context are checked against the true models."""

from __future__ import annotations

import html
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from tests.same_output import assert_same_output
from toolchain.cli import main
from toolchain.errors import InputError
from toolchain.ident.lti import StateSpaceModel
from toolchain.ident.subspace import moesp
from toolchain.logs import read_log
from toolchain.sim import sampled, scenario, simulate
from toolchain.sim.lane_keeping import LaneKeepingProfile, controller_model, discrete_model, lqg_design
from toolchain.system import load_system, scenario_defaults

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "datasets" / "lane_keeping"
FREQUENCIES = np.array([0.3, 1.0, 3.0, 10.0])  # rad/s, up to a third of Nyquist (31 rad/s)


@pytest.fixture(scope="module")
def lk():
    return load_system("lane_keeping")


@pytest.fixture(scope="module")
def profile(lk):
    return LaneKeepingProfile.from_system(lk)


def _response(A, B, C, D, w, Ts):
    z = np.exp(1j * w * Ts)
    return C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D


def _straight(lk, name, duration, window, seed=4):
    """A scenario on the lane centre (offset 0) so that the attack's effect is the only one."""
    scen = replace(scenario(name, duration, attack_window=window, system=lk), setpoints=((0.0, 0.0),))
    return sampled(simulate(lk, scen, duration, seed)).samples


def test_description_declares_a_mimo_plant_an_lqg_controller_and_torque_context(lk, system):
    assert lk.loops["lateral"].outputs == ("lateral_error", "yaw_error") and lk.loops["lateral"].integrating
    assert not lk.loops["controller"].tracking_error and len(lk.loops["controller"].inputs) == 3
    assert system.loops["controller"].tracking_error  # the DC motor's PID acts on setpoint - speed
    assert lk.loops["torque"].load_direction == "either"


def test_bad_scenarios_table_names_the_key(tmp_path):
    text = (DATA / "system.toml").read_text().replace('kind = "offset"\nmagnitude = 0.2', 'kind = "sideways"\nmagnitude = 0.2')
    (tmp_path / "system.toml").write_text(text)
    (tmp_path / "lane_keeping.dbc").write_bytes((DATA / "lane_keeping.dbc").read_bytes())
    with pytest.raises(InputError) as err:
        load_system(tmp_path / "system.toml")
    assert "scenarios.sensor.kind" in str(err.value) and "must be one of" in str(err.value)


def test_same_seed_same_bus(lk):
    a = simulate(lk, scenario("S4", 6.0, system=lk), 6.0, 3)
    b = simulate(lk, scenario("S4", 6.0, system=lk), 6.0, 3)
    assert [(f.t_us, f.can_id, f.data) for f in a.frames] == [(f.t_us, f.can_id, f.data) for f in b.frames]
    assert sum(f.injected for f in a.frames) > 0


def test_fig6_internal_sensor_bias_moves_the_vehicle_by_its_size(lk):
    """Fig. 6(a): a +0.2 m bias on the camera's lateral error after t = 5 s puts the vehicle
    0.2 m the other way: the controller centres what it is told."""
    t = _straight(lk, "S2", 20.0, (5.0, 20.0))
    before = t.true_lateral_error[(t.t > 2) & (t.t < 5)].mean()
    after = t.true_lateral_error[(t.t > 10) & (t.t < 20)].mean()
    assert abs(before) < 0.03
    assert after == pytest.approx(-0.2, abs=0.03)
    assert t.lateral_error[(t.t > 10)].mean() == pytest.approx(0.0, abs=0.03)  # what the camera reports


def test_fig7_injected_steering_drives_the_vehicle_out_of_its_lane(lk):
    """Fig. 7(a): the attacker's steering frames at 10x the loop rate are all applied (the
    actuator rejects only commands closer than 10 ms): the vehicle leaves its lane within
    seconds, while the legitimate controller keeps sending its own commands."""
    t = _straight(lk, "S8", 12.0, (5.0, 12.0))
    band = scenario_defaults(lk).safe_band  # 0.95 m: a 1.8 m wide car in a 3.7 m lane
    assert not (np.abs(t.true_lateral_error[t.t < 5]) > band).any()
    out = np.flatnonzero(np.abs(t.true_lateral_error.to_numpy()) > band)
    assert out.size and 5.0 < t.t.iloc[out[0]] < 8.0
    result = simulate(lk, replace(scenario("S8", 12.0, attack_window=(5.0, 12.0), system=lk),
                                  setpoints=((0.0, 0.0),)), 12.0, 4)
    steering_id = lk.signals["steering"].can_id
    genuine = [f for f in result.frames if f.can_id == steering_id and not f.injected]
    injected = [f for f in result.frames if f.can_id == steering_id and f.injected]
    assert len(genuine) == 120 and len(injected) > 9 * 60


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    out = tmp_path_factory.mktemp("lk") / "model.json"
    assert main(["identify", "--system", "lane_keeping", "-o", str(out)]) == 0
    return json.loads(out.read_text()), out


def test_identify_recovers_the_four_state_plant_from_closed_loop_logs(identified, lk, profile):
    """Measured on the reference log (20 min): poles 0.400 +- 0.248j (true 0.443 +- 0.243j), 0.990
    and 1.008 (true: a double pole at 1); |G_id / G_true| within 0.91-1.01 and the phase within
    16 degrees from 0.3 to 10 rad/s (at 0.1 rad/s, inside the closed loop's bandwidth where the
    integrators dominate and feedback holds the vehicle still, the gain is 0.55)."""
    data, _ = identified
    model = StateSpaceModel.from_json(data["models"]["lateral"])
    assert data["validation"]["lateral"]["closed_loop_data"] and model.n_states == 4
    Ad, Bd, C = discrete_model(profile, lk.sample_time, bus_units=True)
    poles = np.sort_complex(model.poles())
    true = np.sort_complex(np.linalg.eigvals(Ad))
    assert np.all(np.abs(poles[2:] - 1.0) < 0.01)  # the two integrators (heading, lateral position)
    assert np.max(np.abs(poles[:2] - true[:2])) < 0.15  # the fast lateral/yaw pair, |z| ~ 0.5: weakly excited
    for w in FREQUENCIES:
        ratio = _response(model.A, model.B, model.C, model.D, w, lk.sample_time) / _response(Ad, Bd, C, 0, w, lk.sample_time)
        assert np.all(np.abs(np.abs(ratio) - 1.0) < 0.15), (w, ratio)
        assert np.all(np.abs(np.angle(ratio, deg=True)) < 20.0), (w, ratio)


def test_po_moesp_on_the_same_closed_loop_data_is_biased(lk, profile):
    """Why identify uses the predictor-based method: the feedback biases PO-MOESP."""
    t = read_log(DATA / "identify.csv", lk).samples
    u, y = t[["steering"]].to_numpy(), t[["lateral_error", "yaw_error"]].to_numpy()
    biased = moesp([(u, y)], order=4)
    Ad, Bd, C = discrete_model(profile, lk.sample_time, bus_units=True)
    worst = max(float(np.max(np.abs(np.abs(_response(biased.A, biased.B, biased.C, biased.D, w, lk.sample_time)
                                            / _response(Ad, Bd, C, 0, w, lk.sample_time)) - 1.0)))
                for w in FREQUENCIES)
    assert worst > 0.5


def test_identify_recovers_the_lqg_controller_with_feedthrough(identified, lk, profile):
    data, _ = identified
    model = StateSpaceModel.from_json(data["models"]["controller"])
    Ac, Bc, Cc, Dc = controller_model(lqg_design(profile, lk.sample_time), profile.angle_unit)
    assert model.inputs == ["lane_offset", "lateral_error", "yaw_error"] and model.input_transform == "identity"
    assert np.all(np.abs(model.D - Dc) < 0.01 * np.abs(Dc))  # each input's feed-through within 1 %, none 0
    assert data["validation"]["controller"]["passed"]
    against = data["validation"]["controller"]["against_simulator"]  # what identify itself reports
    assert against["worst_gain_error"] < 0.01 and against["worst_phase_error_deg"] < 1.0
    assert data["validation"]["lateral"]["against_simulator"]["worst_gain_error"] < 0.15
    assert np.max(np.abs(np.sort_complex(model.poles()) - np.sort_complex(np.linalg.eigvals(Ac)))) < 0.01
    for w in FREQUENCIES:
        ratio = _response(model.A, model.B, model.C, model.D, w, lk.sample_time) / _response(Ac, Bc, Cc, Dc, w, lk.sample_time)
        assert np.all(np.abs(ratio - 1.0) < 0.02), (w, ratio)


def test_identify_models_the_steering_torque_from_the_steering(identified, lk, profile):
    data, _ = identified
    model = StateSpaceModel.from_json(data["models"]["torque"])
    Ad, _, _ = discrete_model(profile, lk.sample_time)
    fast = np.sort_complex(np.linalg.eigvals(Ad))[:2]  # the front-axle force follows the lateral/yaw modes
    poles = model.poles()
    assert all(np.min(np.abs(poles - p)) < 0.02 for p in fast)


@pytest.fixture(scope="module")
def calibrated(identified, tmp_path_factory):
    _, model = identified
    out = tmp_path_factory.mktemp("lk") / "calibration.json"
    assert main(["calibrate", "--system", "lane_keeping", "--model", str(model), "--pfa", "1e-6", "-o", str(out)]) == 0
    return json.loads(out.read_text())


def test_calibrate_tunes_a_two_output_chi_square_detector(calibrated, lk, profile):
    det = calibrated["detectors"]["lateral"]
    assert det["dof"] == 2
    assert det["threshold"].get("g", det["threshold"].get("b")) >= stats.chi2.isf(1e-6, 2) - 1e-9
    options = {(o["estimation"], o["threshold"]): o for o in det["report"]["options"]}
    # the nominal filter's tuning: mean NIS inside its 99 % interval around 2 (two outputs), white
    assert options[("fixed", "fixed")]["consistent"]
    assert options[("fixed", "fixed")]["mean_nis"] == pytest.approx(2.0, abs=0.1)
    R = np.asarray(det["R"])  # the chosen detector's: the camera's noise (measured 0.90 and 0.94 of it)
    assert R[0, 0] == pytest.approx(profile.lateral_noise_std ** 2, rel=0.15)
    assert R[1, 1] == pytest.approx((profile.yaw_noise_std / profile.angle_unit) ** 2, rel=0.15)  # mrad^2


def test_context_aware_detector_ignores_side_wind(calibrated):
    """The paper's point on the second system: side wind moves the vehicle as a sensor attack
    would; the steering torque tells them apart."""
    options = {(o["estimation"], o["threshold"]): o for o in calibrated["detectors"]["lateral"]["report"]["options"]}
    chosen = calibrated["detectors"]["lateral"]["report"]["chosen"]
    assert options[("fixed", "fixed")]["false_alarms_under_load"] > 100
    assert options[(chosen["estimation"], chosen["threshold"])]["false_alarms_under_load"] == 0
    assert options[(chosen["estimation"], chosen["threshold"])]["S2_detected"]


GENERATED = REPO / "generated" / "lane_keeping"


def test_committed_models_and_calibration_are_what_the_stages_produce(identified, calibrated):
    _, model_path = identified
    assert_same_output(model_path.read_bytes(), (GENERATED / "model.json").read_bytes(), "lane_keeping model.json")
    ours = dict(calibrated, source=None)
    theirs = dict(json.loads((GENERATED / "calibration.json").read_text()), source=None)
    # (the source block names the model file's path, which differs here)
    # its ALS noise estimates amplify the kernels' last-digit differences: 1.3e-5 relative at most, measured
    assert_same_output(json.dumps(ours, indent=1).encode(), json.dumps(theirs, indent=1).encode(), "calibration.json",
                       rtol=1e-4)


@pytest.fixture(scope="module")
def localized(tmp_path_factory):
    out = tmp_path_factory.mktemp("lk") / "localization.json"
    assert main(["localize", "--system", "lane_keeping", "--calibration", str(GENERATED / "calibration.json"),
                 "--model", str(GENERATED / "model.json"), "--runs", "10", "--sensitivity-runs", "4", "--jobs", "2",
                 "-o", str(out)]) == 0  # as the committed table was made (its attacks are declared: the search informs)
    return json.loads(out.read_text()), out


def test_localize_reproduces_the_papers_two_claims(localized):
    """Fig. 6: the 0.2 m camera bias is flagged by the plant residual; Fig. 7: injected steering
    leaves the plant residual quiet, is flagged by the controller residual, and puts the vehicle
    out of its lane -- in every Monte Carlo run."""
    data, _ = localized
    claims = data["paper_claims"]
    assert [c["figure"] for c in claims] == ["Fig. 6", "Fig. 7", "Fig. 7"]
    assert all(c["share"] == 1.0 and c["runs"] == 10 for c in claims), claims
    rows = {tuple(r["pattern"]): r for r in data["rows"]}
    assert data["signals"] == ["r_lateral", "r_controller", "r_torque", "steer_torque_context"]
    assert "S2" in rows[(1, 0, 0, 0)]["scenarios"] and rows[(1, 0, 0, 0)]["attack"] == "sensor/internal"
    assert data["quality"]["scenarios"]["nominal"]["false_alarms_per_hour"] == 0
    assert data["quality"]["scenarios"]["S1"]["false_alarms_per_hour"] == 0  # side wind is no attack


def test_committed_localization_is_what_localize_produces(localized):
    _, path = localized
    ours = dict(json.loads(path.read_text()), source=None)
    theirs = dict(json.loads((GENERATED / "localization.json").read_text()), source=None)
    assert ours == theirs


def test_report_shows_figs_6_and_7_for_lane_keeping(tmp_path):
    out = tmp_path / "report"
    assert main(["report", "--system", "lane_keeping", "--calibration", str(GENERATED / "calibration.json"),
                 "--model", str(GENERATED / "model.json"), "--localization", str(GENERATED / "localization.json"),
                 "-o", str(out)]) == 0
    page = (out / "report.html").read_text()
    assert page.count("<img ") == 3 + 2 + 14
    assert (out / "attack_S2.png").stat().st_size > 10_000 and (out / "attack_S8.png").stat().st_size > 10_000
    assert "Fig. 7: external controller attack (S8) on lane_keeping" in page
    shown = html.unescape(page)
    assert "the stealthy attacker's reach" in shown and "the paper's adaptive thresholding" in shown


def test_fixed_point_widens_to_int32_and_refuses_what_int32_cannot_resolve():
    """The LQG replica's residual is the steering command's rounding: sigma 0.04 mrad beside
    commands of 128 mrad, 2.5 counts in int16; the fixed-point build takes int32 counts (the DC
    motor's fits int16). A residual even int32 cannot resolve is refused, naming it."""
    from toolchain.codegen import build_config, render
    from toolchain.codegen.scaling import fixed_config

    def config():
        return build_config(load_system("lane_keeping"), GENERATED / "calibration.json", GENERATED / "model.json",
                            GENERATED / "localization.json")

    assert fixed_config(config()).width == 32
    assert "typedef int32_t ids_value_t" in render(config(), "avr", "fixed")["ids.h"].decode()
    dc = load_system("dc_motor")
    root = GENERATED.parent
    assert fixed_config(build_config(dc, root / "calibration.json", root / "model.json", root / "localization.json")).width == 16
    cfg = config()
    controller = next(lp for lp in cfg.loops if lp.name == "controller")
    controller.sigma_inv = controller.sigma_inv * 1e14  # a sigma 1e-7 of what it is
    with pytest.raises(ValueError, match="residual of steering .* even in int32"):
        render(cfg, "avr", "fixed")
    render(cfg, "avr", "float")  # float32 has the range


def test_detect_flags_injected_steering_on_a_lane_keeping_can_log(tmp_path, capsys):
    """The runtime (the generated C's reference) on a candump log of S8: the first alarm comes
    from the controller residual, not the plant's, within two samples of the attack's start."""
    log = tmp_path / "s8.log"
    assert main(["simulate", "--system", "lane_keeping", "--scenario", "S8", "--duration", "20", "--seed", "5",
                 "-o", str(log)]) == 0
    capsys.readouterr()
    assert main(["detect", str(log), "--json", "--system", "lane_keeping",
                 "--calibration", str(GENERATED / "calibration.json"), "--model", str(GENERATED / "model.json"),
                 "--localization", str(GENERATED / "localization.json")]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    summary, events = lines[-1], lines[:-1]
    assert summary["alarm"] and 6.6 <= summary["first_alarm_t"] <= 6.8
    assert "controller" in summary["localized"]["target"] and summary["localized"]["class"] == "external"
    timing = [e for e in events if e["kind"] == "timing"]  # the injected frames themselves, sent as the controller's
    assert "timing:steering:extra" in timing[0]["residuals"] and timing[0]["target"] == "controller"
    first = next(e for e in events if e["kind"] != "timing")
    assert "r_controller" in first["residuals"] and "r_lateral" not in first["residuals"]  # Fig. 7


def test_road_banking_is_context_not_an_attack(lk):
    """A 4 degree banked stretch pulls the vehicle sideways as side wind does (1080 N of gravity
    across the road): the steering torque shows it, the calibrated detectors stay quiet; the
    context-blind plant detector (the paper's baseline) does not."""
    from toolchain.detectors.artifact import context_of, load_detectors, load_model, loop_data
    from toolchain.detectors.detector import baseline_detector
    from toolchain.sim.scenarios import LoadEpisode, Scenario

    scen = Scenario("banked", "nominal driving onto a banked stretch",
                    loads=(LoadEpisode(8.0, 22.0, 4.0, ramp=2.0, channel="bank"),))
    log = sampled(simulate(lk, scen, 30.0, 21))
    model_data = load_model(GENERATED / "model.json", lk)
    detectors = load_detectors(GENERATED / "calibration.json", lk, model_data)
    band = json.loads((GENERATED / "localization.json").read_text())["context_band"]
    c = context_of(lk, model_data, log)
    on_bank = (log.samples.t > 12) & (log.samples.t < 21)
    assert np.median(c[on_bank.to_numpy()]) > band
    for name, det in detectors.items():
        d = loop_data(lk, det, log, model_data)
        assert not det.alarms(d.u[0], d.y[0], d.c[0])[50:].any(), name
    blind = baseline_detector(detectors["lateral"], 1e-6)
    d = loop_data(lk, blind, log, model_data)
    assert blind.alarms(d.u[0], d.y[0], None)[50:].sum() > 0  # where the bank begins and ends (4 samples here)


def test_load_channels_parse_and_a_testbed_refuses_one_it_lacks(tmp_path, capsys):
    from toolchain.sim.scenarios import parse_load

    ep = parse_load("10:20:4:2:bank")
    assert (ep.start, ep.stop, ep.torque, ep.ramp, ep.channel) == (10.0, 20.0, 4.0, 2.0, "bank")
    with pytest.raises(InputError, match="START:STOP:TORQUE"):
        parse_load("10:20:4:2:9x")
    assert main(["simulate", "--scenario", "S1", "--duration", "5", "--load", "1:2:3:0:bank",
                 "-o", str(tmp_path / "x.csv")]) == 2  # the DC motor has no road
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no disturbance 'bank'" in err[0] and not (tmp_path / "x.csv").exists()
