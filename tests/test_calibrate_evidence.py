"""Calibration end to end: the committed artifacts regenerated, the false-alarm target met on
fresh data, the artifact deterministic. Apart from test_calibrate.py's building blocks so that
the suite's two workers share the heavy ones."""

from __future__ import annotations

import json
from pathlib import Path

from scipy import stats

from tests.same_output import SOLVER_RTOL, assert_same_output
from tests.test_calibrate import DATASET, REFERENCE, _alarm_counts
from toolchain.cli import main


def test_committed_artifacts_are_what_the_stages_write(tmp_path, monkeypatch):
    """generated/ holds the output for the default dataset: regenerated, byte for byte."""
    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    model, calibration = tmp_path / "model.json", tmp_path / "calibration.json"
    assert main(["identify", "-o", str(model)]) == 0  # default logs: the system's [datasets]
    assert_same_output(model.read_bytes(), (root / "generated" / "model.json").read_bytes(), "model.json")
    assert main(["calibrate", "--pfa", "1e-6", "--model", "generated/model.json", "-o", str(calibration)]) == 0
    assert_same_output(calibration.read_bytes(), (root / "generated" / "calibration.json").read_bytes(), "calibration.json",
                       SOLVER_RTOL)


def test_each_detector_meets_p_1e3_on_fresh_nominal_data(tmp_path, system):
    from toolchain.calibrate.search import calibrate
    from toolchain.sim import sampled, scenario, simulate, write_outputs
    from toolchain.sim.scenarios import parse_load, with_extra

    nominal, load = tmp_path / "nominal.csv", tmp_path / "load.csv"
    # 1500 s: the 1e-3 quantile rests on about 30 exceedances, so the calibration's own sampling
    # error stays well inside the test's interval
    write_outputs(simulate(system, scenario("nominal", 1500.0), 1500.0, 21), [nominal])
    loads = tuple(parse_load(t) for t in ("50:150:0.3:0.5", "250:350:0.5:0.5", "450:550:0.6:0.5"))
    write_outputs(simulate(system, with_extra(scenario("S1", 600.0), loads=loads), 600.0, 22), [load])
    calibration = calibrate(system, REFERENCE / "generated" / "model.json", [nominal], [load], 1e-3)
    # alarms cluster at setpoint steps (and the encoder makes the residual power lumpy), so one
    # run's count is overdispersed: pool three independent fresh runs
    totals, n = {}, 0
    for seed in (77, 78, 79):
        fresh = sampled(simulate(system, scenario("nominal", 1000.0), 1000.0, seed))
        n += len(fresh.samples) - 100
        for name, k in _alarm_counts(calibration, system, fresh).items():
            totals[name] = totals.get(name, 0) + k
    for name, k in totals.items():
        lo = stats.beta.ppf(0.005, k, n - k + 1) if k else 0.0  # 99 % Clopper-Pearson interval
        hi = stats.beta.ppf(0.995, k + 1, n - k)
        replica = calibration.detectors[name].replica
        if replica is not None and replica.rounding_deadband:  # what rounding explains is not judged: P is a bound
            assert lo <= 1e-3, (name, k, n)
        else:
            assert lo <= 1e-3 <= hi, (name, k, n)


def test_calibration_artifact_is_complete_and_deterministic(tmp_path, capsys):
    out1, out2 = tmp_path / "a.json", tmp_path / "b.json"
    args = ["calibrate", str(DATASET / "nominal.csv"), "--load", str(DATASET / "load.csv"), "--pfa", "1e-6",
            "--model", str(REFERENCE / "generated" / "model.json"), "--impact-horizon", "0"]
    assert main(args + ["-o", str(out1)]) == 0
    assert main(args + ["-o", str(out2)]) == 0
    assert out1.read_bytes() == out2.read_bytes()
    data = json.loads(out1.read_text())
    assert data["pfa"] == 1e-6 and set(data["detectors"]) == {"speed", "controller", "current", "armature"}
    for det in data["detectors"].values():
        assert {"Q", "R", "K", "Sigma", "dof", "threshold", "estimation", "achieved_pfa", "pfa_upper_95",
                "samples_used"} <= set(det)
        assert det["threshold"]["kind"] in ("fixed", "adaptive") and det["pfa_upper_95"] > 1e-6
    out = capsys.readouterr().out
    assert "paper hand-set" in out and "confirming 1e-06 takes about 3e+06 samples" in out
