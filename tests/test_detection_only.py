"""Every stage runs without the ones that cannot apply: an IDS built without a localization
table detects, each alarm reported with its residuals as "not localized"; a system without CAN
(no DBC) gets C with ids_step only; a system without a testbed goes through the pipeline to the
end, the localize stage said not to apply and why. The C agrees with the Python reference bit
for bit, on the host and under simavr, as the localized builds do."""

from __future__ import annotations

import contextlib
import importlib
import io
import json

import numpy as np
import pytest

from tests.synthetic import first_order
from tests.test_codegen import GEN, NUMERICS, _assert_same, _trace
from toolchain.cli import main
from toolchain.codegen import build_config, reference_ids, render
from toolchain.codegen import harness as ids_c
from toolchain.codegen.reference import ROW_NOT_LOCALIZED
from toolchain.codegen.scaling import encode
from toolchain.logs import read_log
from toolchain.runtime import IdsRuntime
from toolchain.system import load_system

STM32 = """
name = "bench_motor"
description = "a motor on a bench: voltage -> speed, no controller, no CAN"
sample_time = 0.01
[csv]
time_column = "t"
[signals.voltage]
unit = "V"
column = "voltage"
range = [-12.0, 12.0]
[signals.speed]
unit = "rad/s"
column = "speed"
[roles]
plant_inputs = ["voltage"]
plant_outputs = ["speed"]
[loops.speed]
kind = "plant"
inputs = ["voltage"]
outputs = ["speed"]
[ecus]
"""


def _bench_log(path, seed: int, n: int = 3000, bias_from: int | None = None) -> None:
    """A first-order motor driven by a random voltage, with encoder-like noise; from `bias_from`
    on, the speed sensor reads 3 rad/s high (a sensor attack)."""
    u, y = first_order(n, 0.9, 0.5, (-10, 10), 25, 0.05, seed)
    if bias_from is not None:
        y[bias_from:] += 3.0
    rows = ["t,voltage,speed"] + [f"{k * 0.01:.2f},{u[k]:.4f},{y[k]:.4f}" for k in range(n)]
    path.write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench_motor")
    (d / "system.toml").write_text(STM32)
    for name, seed, bias in (("identify.csv", 1, None), ("nominal.csv", 2, None), ("attack.csv", 3, 2000)):
        _bench_log(d / name, seed, bias_from=bias)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["pipeline", "--system", str(d / "system.toml"), "--identify-logs", str(d / "identify.csv"),
                     "--nominal", str(d / "nominal.csv"), "--pfa", "1e-4", "--out", str(d / "out")]) == 0
    (d / "pipeline.txt").write_text(printed.getvalue())
    return d


def test_a_system_without_testbed_or_can_goes_through_the_pipeline(bench, capsys):
    """Localized on the model-based testbed, with the scenarios its topology rules out said."""
    system = str(bench / "system.toml")
    out = (bench / "pipeline.txt").read_text()
    assert "localization from the model-based testbed" in out and "report: " in out
    loc = json.loads((bench / "out" / "localization.json").read_text())
    assert loc["testbed"] == "model" and loc["scenarios_run"] == ["nominal", "S2", "S6"]  # S6 at 90 %: a row still
    assert loc["scenarios_not_run"]["S4"] == "no CAN: nothing to inject frames into"
    assert loc["scenarios_not_run"]["S12"].startswith("no controller loop")
    assert loc["scenarios_not_run"]["S1"].startswith("no load log")
    assert [r["attack"] for r in loc["rows"]] == ["actuator/internal or sensor/internal"]  # one residual: S2 = S6
    for d in ("avr", "avr-fixed"):
        header = (bench / "out" / d / "ids.h").read_text()
        assert "void ids_on_frame" not in header and "#define IDS_LOCALIZED 1" in (bench / "out" / d / "ids_config.h").read_text()
    html = (bench / "out" / "report" / "report.html").read_text()
    assert "comes from the model-based testbed" in html and "Scenarios not run" in html
    artifacts = ["--system", system, "--calibration", str(bench / "out" / "calibration.json"),
                 "--model", str(bench / "out" / "model.json")]
    assert main(["detect", str(bench / "attack.csv"), *artifacts, "--localization", "none", "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    events, summary = lines[:-1], lines[-1]
    assert events and all(e["attack"] == "not localized" and e["residuals"] == ["r_speed"] for e in events)
    assert summary["not_localized"] and summary["first_alarm_residuals"] == ["r_speed"]
    assert any(19.99 <= e["t"] <= 20.2 for e in events), events  # the attack from t = 20 s
    assert main(["detect", str(bench / "attack.csv"), *artifacts, "--localization",
                 str(bench / "out" / "localization.json")]) == 0
    assert "localized: actuator/sensor (internal)" in capsys.readouterr().out


@pytest.mark.parametrize("numeric", NUMERICS)
def test_can_less_c_matches_its_reference(bench, numeric, tmp_path):
    system = load_system(bench / "system.toml")
    out = bench / "out"
    cfg = build_config(system, out / "calibration.json", out / "model.json", None)
    assert not cfg.can and not cfg.localized
    for name, content in render(cfg, "avr", numeric).items():
        (tmp_path / name).write_bytes(content)
    values = read_log(bench / "attack.csv", system).samples[list(system.signals)].to_numpy(float)
    values = encode(cfg, values) if numeric == "fixed" else values.astype(np.float32)
    ref = reference_ids(cfg, numeric)
    outs = [ref.step(v) for v in values]
    assert any(o.row == ROW_NOT_LOCALIZED for o in outs)
    exe = ids_c.build_host(tmp_path, tmp_path)
    _assert_same(ids_c.run_host(exe, ids_c.step_records(values), len(cfg.loops)), outs, f"bench {numeric}")
    if ids_c.avr_tools_missing() is None:
        avr = ids_c.build_avr(tmp_path, tmp_path)
        _assert_same(ids_c.run_avr(avr, ids_c.step_records(values[:600]), len(cfg.loops)), outs[:600],
                     f"bench {numeric} avr")


@pytest.mark.parametrize("numeric", NUMERICS)
def test_an_ids_without_localization_detects_as_the_localized_one(numeric, tmp_path):
    """The same detectors, alarms and residual powers as with the table; the rows say "not
    localized" where the localized build names an attack."""
    system = load_system("dc_motor")
    with_table = build_config(system, GEN / "calibration.json", GEN / "model.json", GEN / "localization.json")
    without = build_config(system, GEN / "calibration.json", GEN / "model.json", None)
    for name, content in render(without, "avr", numeric).items():
        (tmp_path / name).write_bytes(content)
    exe = ids_c.build_host(tmp_path, tmp_path)
    values = _trace("S3").samples[list(system.signals)].to_numpy(float)
    values = encode(without, values) if numeric == "fixed" else values.astype(np.float32)
    a, b = reference_ids(with_table, numeric), reference_ids(without, numeric)
    outs_a, outs_b = [a.step(v) for v in values], [b.step(v) for v in values]
    loops = (1 << len(without.loops)) - 1
    assert [o.flags & loops for o in outs_a] == [o.flags & loops for o in outs_b]
    assert {o.row for o in outs_b} <= {-1, -3, ROW_NOT_LOCALIZED} and ROW_NOT_LOCALIZED in {o.row for o in outs_b}
    _assert_same(ids_c.run_host(exe, ids_c.step_records(values), len(without.loops)), outs_b, f"no table {numeric}")
    ids = IdsRuntime(system, GEN / "calibration.json", GEN / "model.json", None, numeric)
    events = [e for v, t in zip(_trace("S3").samples[list(system.signals)].to_numpy(float),
                                _trace("S3").samples["t"]) if (e := ids.feed(list(v), t)) is not None]
    assert events and all(e.attack == "not localized" and e.residuals for e in events)
    assert "not localized (no localization table)" in ids.summary_line()


CONSISTENCY = """
name = "wheels"
description = "a vehicle's speed sensor against its two front wheel speeds: sensor consistency, no controller"
sample_time = 0.02
[signals.wheel_fl]
column = "wheel_fl"
[signals.wheel_fr]
column = "wheel_fr"
[signals.speed]
column = "speed"
[roles]
plant_inputs = ["wheel_fl", "wheel_fr"]
plant_outputs = ["speed"]
[loops.left]
kind = "plant"
inputs = ["wheel_fl"]
outputs = ["speed"]
[loops.right]
kind = "plant"
inputs = ["wheel_fr"]
outputs = ["speed"]
[ecus]
"""


def _wheels_log(path, seed: int, n: int = 4000) -> None:
    """Wheel speeds of a car changing speed every second; the speed sensor lags them a little."""
    v, speed = first_order(n, 0.8, 0.2, (10.0, 30.0), 50, 0.03, seed)
    rng = np.random.default_rng(seed + 100)
    fl, fr = v + rng.normal(0, 0.05, n), v + rng.normal(0, 0.05, n)
    rows = ["t,wheel_fl,wheel_fr,speed"] + [f"{k * 0.02:.2f},{fl[k]:.4f},{fr[k]:.4f},{speed[k]:.4f}" for k in range(n)]
    path.write_text("\n".join(rows) + "\n")


def test_several_plant_loops_and_no_controller_go_through_the_pipeline(tmp_path, capsys):
    """Sensor consistency (the speed against each wheel speed): two plant loops, no controller,
    no CAN, no context; localized on the model-based testbed with what its topology allows."""
    (tmp_path / "wheels.toml").write_text(CONSISTENCY)
    for name, seed in (("identify.csv", 1), ("nominal.csv", 2)):
        _wheels_log(tmp_path / name, seed)
    assert main(["pipeline", "--system", str(tmp_path / "wheels.toml"), "--identify-logs", str(tmp_path / "identify.csv"),
                 "--nominal", str(tmp_path / "nominal.csv"), "--pfa", "1e-4", "--out", str(tmp_path / "out"),
                 "--no-report"]) == 0
    loc = json.loads((tmp_path / "out" / "localization.json").read_text())
    assert loc["testbed"] == "model" and loc["signals"] == ["r_left", "r_right"]
    assert loc["scenarios_run"] == ["nominal", "S2", "S6"]
    s2 = loc["quality"]["scenarios"]["S2"]
    assert s2["detection_rate"] == 1.0  # a biased speed sensor breaks both relations
    assert [r["pattern"] for r in loc["rows"] if "S2" in r["scenarios"]] == [[1, 1]]


def test_the_smallest_detected_attack_is_found_and_an_undetectable_one_is_no_row(bench, tmp_path, monkeypatch):
    """localize's sensitivity: S2 has a minimum below what the table is built at (twice it: the
    description declares none). A scenario no run detects at any magnitude is no row: with every
    search run undetected (an IDS blind to every attack), the pipeline says there is no table,
    and why, instead of printing an empty one."""
    from toolchain.commands.pipeline import localization_lines
    search = importlib.import_module("toolchain.localize.sensitivity")  # the package exports its function
    loc = json.loads((bench / "out" / "localization.json").read_text())
    s2 = loc["sensitivity"]["S2"]
    assert 0 < s2["minimum"] < 0.10 and s2["table_magnitude"] == pytest.approx(2 * s2["minimum"])
    assert s2["table_from"].startswith("2 x the minimum")
    shares = dict((m, share) for m, share in s2["tried"])
    assert all(shares[m] >= 0.95 for m in shares if m >= s2["minimum"])  # detected from there up
    assert shares[max(m for m in shares if m < s2["minimum"])] < 0.95
    assert max(shares) == 1.0  # up to +100 %
    real = search.run_all
    monkeypatch.setattr(search, "run_all", lambda specs, *a, **k: [dict(r, delay=None) for r in real(specs, *a, **k)])
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["localize", "--system", str(bench / "system.toml"), "--calibration", str(bench / "out" / "calibration.json"),
                     "--model", str(bench / "out" / "model.json"), "--runs", "2", "-o",
                     str(tmp_path / "localization.json")]) == 0
    blind = json.loads((tmp_path / "localization.json").read_text())
    assert set(blind["scenarios_undetected"]) == {"S2", "S6"} and blind["scenarios_run"] == ["nominal"]
    assert not blind["rows"] and "most the signal allows" in blind["scenarios_undetected"]["S2"]
    lines = localization_lines(blind)
    assert lines[-1].startswith("localization table: none. No scenario's attack was detected at any magnitude")
    assert any(line.startswith("  S2   not detected in 95% at any magnitude") for line in lines)
