"""Regimes: structured error confined to where a signal sits at a bound (a sensor's dead zone)
gets its own threshold, so that it does not set every other sample's; the batch detector, the
reference and the C agree on where the regime holds, bit for bit."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from tests.conftest import REPO
from tests.test_codegen import NUMERICS, _assert_same
from tests.test_detection_only import STM32
from toolchain.cli import main
from toolchain.codegen import build_config, reference_ids, render
from toolchain.codegen import harness as ids_c
from toolchain.codegen.scaling import encode
from toolchain.logs import read_log
from toolchain.system import load_system

SYSTEM = STM32.replace('name = "bench_motor"', 'name = "crawl_motor"').replace(
    "a motor on a bench: voltage -> speed, no controller, no CAN",
    "a motor whose speed sensor reads 0 below a crawl (a wheel-speed sensor's dead zone)")

DEAD_ZONE = 1.5  # rad/s: the sensor reads 0 below it
STEP = 0.05  # the sensor's grid


def _log(path, seed: int, n: int = 6000, bias_from: int | None = None, bias: float = 0.0) -> None:
    """A first-order motor on a random voltage that rests near 0 a tenth of the time; the sensor
    reads on a 0.05 rad/s grid and 0 below the dead zone. From `bias_from` on it reads `bias` high."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(2.0, 10.0, n // 50 + 1) * rng.choice([-1, 1], n // 50 + 1)
    levels[rng.random(levels.size) < 0.12] = 0.0  # standstill episodes
    u = np.repeat(levels, 50)[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] + 0.5 * u[k - 1]
    measured = np.round((y + rng.normal(0, 0.08, n)) / STEP) * STEP
    measured[np.abs(y) < DEAD_ZONE] = 0.0
    if bias_from is not None:
        measured[bias_from:] += bias
    rows = ["t,voltage,speed"] + [f"{k * 0.01:.2f},{u[k]:.4f},{measured[k]:.4f}" for k in range(n)]
    path.write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def crawl(tmp_path_factory):
    d = tmp_path_factory.mktemp("crawl_motor")
    (d / "system.toml").write_text(SYSTEM)
    for name, seed in (("identify.csv", 1), ("nominal.csv", 2), ("nominal2.csv", 4)):
        _log(d / name, seed)
    _log(d / "attack.csv", 3, bias_from=3000, bias=0.4)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["pipeline", "--system", str(d / "system.toml"), "--identify-logs", str(d / "identify.csv"),
                     "--nominal", str(d / "nominal.csv"), str(d / "nominal2.csv"), "--pfa", "1e-5",
                     "--out", str(d / "out")]) == 0
    (d / "pipeline.txt").write_text(printed.getvalue())
    return d


def _speed_detector(crawl) -> dict:
    return json.loads((crawl / "out" / "calibration.json").read_text())["detectors"]["speed"]


def test_calibrate_confines_the_dead_zone_to_a_regime_of_its_own(crawl):
    det = _speed_detector(crawl)
    regime, found = det["regime"], det["report"]["regime"]
    assert found["adopted"] and regime["signal"] == "speed"
    assert regime["low"] == pytest.approx(-STEP / 2) and regime["high"] == pytest.approx(STEP / 2)  # around 0, half the grid
    assert 1 <= regime["hold"] <= 50
    # the dead zone's samples set the threshold of all of them; the others ask for far less
    assert det["threshold"]["g"] * 2 <= regime["g"] == found["g_all_samples"]
    assert 0.02 < found["share"] < 0.5 and found["ratio_inside"] > 2 * found["ratio_outside"]
    assert "judged against" in found["why"]  # the attacker's gain, said
    printed = (crawl / "pipeline.txt").read_text()
    assert "regime: while speed reads between" in printed
    assert "health of each detector" in printed and "  speed        weak" in printed  # the regime costs detection


def test_the_regime_leaves_the_other_samples_their_own_sensitivity(crawl, capsys):
    """A 0.4 rad/s bias (5 sigma of the sensor noise) at speed: found with the regime's split,
    missed by the threshold the dead zone alone would set."""
    out = crawl / "out"
    args = ["--system", str(crawl / "system.toml"), "--model", str(out / "model.json"), "--localization", "none",
            "--json"]
    assert main(["detect", str(crawl / "attack.csv"), "--calibration", str(out / "calibration.json"), *args]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["alarm"] and 30.0 <= summary["first_alarm_t"] <= 30.0 + 0.5
    assert main(["detect", str(crawl / "nominal.csv"), "--calibration", str(out / "calibration.json"), *args]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["alarm"] is False
    cal = json.loads((out / "calibration.json").read_text())
    speed = cal["detectors"]["speed"]
    speed["threshold"]["g"] = speed.pop("regime")["g"]  # one threshold for every sample, as before regimes
    (crawl / "one_threshold.json").write_text(json.dumps(cal))
    assert main(["detect", str(crawl / "attack.csv"), "--calibration", str(crawl / "one_threshold.json"), *args]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["alarm"] is False


@pytest.mark.parametrize("numeric", NUMERICS)
def test_the_c_holds_the_regime_where_the_reference_does(crawl, numeric, tmp_path):
    system = load_system(crawl / "system.toml")
    out = crawl / "out"
    cfg = build_config(system, out / "calibration.json", out / "model.json", None)
    lp = cfg.loops[0]
    assert lp.regime is not None
    for name, content in render(cfg, "avr", numeric).items():
        (tmp_path / name).write_bytes(content)
    values = read_log(crawl / "attack.csv", system).samples[list(system.signals)].to_numpy(float)
    values = encode(cfg, values) if numeric == "fixed" else values.astype(np.float32)
    ref = reference_ids(cfg, numeric)
    outs, held = [], 0
    for v in values:
        outs.append(ref.step(v))
        held += bool(ref.loops[0].regime_left)
    assert 0.02 * len(values) < held < 0.5 * len(values)  # the regime comes and goes
    exe = ids_c.build_host(tmp_path, tmp_path)
    _assert_same(ids_c.run_host(exe, ids_c.step_records(values), len(cfg.loops)), outs, f"crawl {numeric}")
    if ids_c.avr_tools_missing() is None:
        avr = ids_c.build_avr(tmp_path, tmp_path)
        _assert_same(ids_c.run_avr(avr, ids_c.step_records(values[:800]), len(cfg.loops)), outs[:800],
                     f"crawl {numeric} avr")


def test_the_batch_detector_and_the_reference_agree_on_the_alarms(crawl):
    from toolchain.detectors.artifact import load_detectors, load_model, loop_data_of
    system = load_system(crawl / "system.toml")
    out = crawl / "out"
    model = load_model(out / "model.json", system)
    det = load_detectors(out / "calibration.json", system, model)["speed"]
    log = read_log(crawl / "attack.csv", system)
    data = loop_data_of(system, det.model, [log], model)
    batch = det.alarms(data.u[0], data.y[0], data.c[0], data.lost[0])
    cfg = build_config(system, out / "calibration.json", out / "model.json", None)
    ref = reference_ids(cfg, "float")
    flags = np.array([ref.step(v).flags & 1 for v in log.samples[list(system.signals)].to_numpy(float).astype(np.float32)])
    assert batch.sum() > 0 and np.mean(batch == flags.astype(bool)) > 0.999


@pytest.mark.parametrize("edit, problem", [
    (lambda r: r.update(signal="current"), "not a signal the loop reads"),
    (lambda r: r.update(low=None, high=None), "needs a low or a high bound"),
    (lambda r: r.update(low=1.0, high=0.0), "must be >= low"),
    (lambda r: r.update(hold=300), "must be 0 to 254"),
])
def test_an_edited_regime_is_refused_naming_its_key(crawl, tmp_path, capsys, edit, problem):
    cal = json.loads((crawl / "out" / "calibration.json").read_text())
    edit(cal["detectors"]["speed"]["regime"])
    (tmp_path / "calibration.json").write_text(json.dumps(cal))
    assert main(["codegen", "--system", str(crawl / "system.toml"), "--model", str(crawl / "out" / "model.json"),
                 "--calibration", str(tmp_path / "calibration.json"), "--localization", "none",
                 "-o", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "detectors.speed.regime" in err and problem in err, err


def test_identify_fits_the_loop_again_without_the_dead_zone_and_says_so(crawl):
    """The model fitted over every sample errs most in the dead zone: identify leaves it out
    (ident/regime.py), fits the stretches outside it, and model.json's report says where and why."""
    model = json.loads((crawl / "out" / "model.json").read_text())
    excluded = model["validation"]["speed"]["regime_excluded"]
    assert excluded["signal"] == "speed" and excluded["low"] == pytest.approx(-STEP / 2)
    assert excluded["high"] == pytest.approx(STEP / 2)
    assert excluded["mse_inside"] >= 10 * excluded["mse_outside"] and excluded["share_of_error"] > 0.5
    assert excluded["fit_percent_outside"] > excluded["fit_percent_all_samples"]
    assert any("identified without the samples where speed" in w for w in model["warnings"])


def test_identify_leaves_a_relation_that_holds_everywhere_as_it_is():
    """The built-in systems' relations hold on all their samples: nothing is left out (their
    committed models are fitted on every sample)."""
    for path in ("generated/model.json", "generated/lane_keeping/model.json"):
        model = json.loads((REPO / path).read_text())
        assert not any("regime_excluded" in v for v in model["validation"].values()), path
