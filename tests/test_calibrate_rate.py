"""The false-alarm target met on fresh data: calibrated at P = 1e-3 on long simulated logs, each
detector's rate on fresh nominal runs lies in its 99 % interval. A file of its own (two minutes)
so that the suite's two workers share the heavy tests."""

from __future__ import annotations

from scipy import stats

from tests.test_calibrate import REFERENCE, _alarm_counts


def test_each_detector_meets_p_1e3_on_fresh_nominal_data(tmp_path, system):
    from toolchain.calibrate.search import CalibrateOptions, calibrate
    from toolchain.sim import sampled, scenario, simulate, write_outputs
    from toolchain.sim.scenarios import parse_load, with_extra

    nominal, load = tmp_path / "nominal.csv", tmp_path / "load.csv"
    # 1500 s: the 1e-3 quantile rests on about 30 exceedances, so the calibration's own sampling
    # error stays well inside the test's interval
    write_outputs(simulate(system, scenario("nominal", 1500.0), 1500.0, 21), [nominal])
    loads = tuple(parse_load(t) for t in ("50:150:0.3:0.5", "250:350:0.5:0.5", "450:550:0.6:0.5"))
    write_outputs(simulate(system, with_extra(scenario("S1", 600.0), loads=loads), 600.0, 22), [load])
    calibration = calibrate(system, REFERENCE / "generated" / "model.json", [nominal], [load], CalibrateOptions(pfa=1e-3))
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
