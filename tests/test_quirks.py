"""Real logs' glitches (toolchain.ident.quirks): values outside a signal's range and isolated
spikes are left out of the fits and reported; a signal full of them is refused; stuck sensors and
counter wraps are reported, not changed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import real_data
from tests.synthetic import first_order
from toolchain.cli import main
from toolchain.errors import NumericalError
from toolchain.ident.quirks import find_quirks, screened
from toolchain.logs import read_log
from toolchain.system import load_system

STM32 = load_system("stm32_motor")


def _motor_csv(path, n=2000, spikes=(), outside=(), seed=1):
    """A first-order motor as the STM32's (a = 0.84, b = 0.181 rad/s per V), in its export format."""
    u, y = first_order(n, 0.84, 0.181, (-12, 12), 10, 0.05, seed)
    for k in spikes:
        y[k] += 40.0
    for k in outside:
        u[k] = -17.2
    rows = "".join(f"{(k + 1) * 0.01:.6f}, {u[k]:.6f}, {y[k]:.6f}\n" for k in range(n))
    path.write_text("SWV ITM Data Console - ITM Port: 0\n" + rows)
    return path


def _fitted_pole(tmp_path, csv) -> float:
    out = tmp_path / f"{csv.stem}.json"
    assert main(["identify", "--system", "stm32_motor", str(csv), "-o", str(out)]) == 0
    A = np.array(json.loads(out.read_text())["models"]["speed"]["A"], float)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def test_a_few_sensor_spikes_are_excluded_and_do_not_move_the_fit(tmp_path, capsys):
    clean = _fitted_pole(tmp_path, _motor_csv(tmp_path / "clean.csv"))
    spiked_csv = _motor_csv(tmp_path / "spiked.csv", spikes=(305, 907, 1404, 1703))
    log, quirks = screened(STM32, read_log(spiked_csv, STM32))
    assert [(q.signal, q.kind, q.samples.tolist()) for q in quirks] == [("speed", "spike", [305, 907, 1404, 1703])]
    assert log.missing["speed"].sum() == 4 and log.samples["speed"].max() < 30
    spiked = _fitted_pole(tmp_path, spiked_csv)
    assert "4 isolated spikes at t = 3.060" in capsys.readouterr().out
    assert abs(spiked - clean) < 0.002, (spiked, clean)
    assert abs(clean - 0.84) < 0.01


def test_a_value_outside_the_signals_range_is_excluded_and_too_many_are_refused(tmp_path):
    few = read_log(_motor_csv(tmp_path / "few.csv", outside=(100, 700)), STM32)
    log, quirks = screened(STM32, few)
    assert [(q.signal, q.kind, len(q.samples)) for q in quirks] == [("voltage", "out of range", 2)]
    assert log.samples["voltage"].between(-12.24, 12.24).all()
    many = read_log(_motor_csv(tmp_path / "many.csv", outside=range(100, 1000, 30)), STM32)
    with pytest.raises(NumericalError, match=r"signal 'voltage': 30 of 2000 samples \(1.5%\) are out of range"):
        screened(STM32, many)


def test_a_stuck_sensor_and_a_counter_wrap_are_reported_and_kept(tmp_path):
    log = read_log(_motor_csv(tmp_path / "m.csv"), STM32)
    speed = log.samples["speed"].to_numpy().copy()
    speed[500:700] = speed[500]  # frozen while the voltage keeps stepping
    log.samples["speed"] = speed
    kinds = {(q.signal, q.kind, int(q.samples[0]), len(q.samples)) for q in find_quirks(STM32, log)}
    assert ("speed", "stuck", 500, 200) in kinds
    assert all(not q.excluded for q in find_quirks(STM32, log))


def test_the_real_motors_closed_loop_logs_are_read_or_refused_for_what_they_carry(tmp_path):
    """pid_rsp.csv logs voltages of -28..-4 V every third sample from t = 1.27 s on a 12.24 V
    supply (the -15.44 V at 1.99 s among them): refused, saying so. random_ref_tracking.csv
    has no such value and is identified."""
    toml = (STM32.path.read_text().replace("skip_rows = 1 ", "skip_rows = 2 ")
            .replace('name = "stm32_motor"', 'name = "stm32_closed"'))
    assert "skip_rows = 2" in toml  # the banner and the header that lost its first letter
    system = tmp_path / "closed.toml"
    system.write_text(toml)
    with pytest.raises(NumericalError, match=r"'voltage': 94 of 501 samples \(18.8%\) are out of range "
                                             r"\(first at t = 1.270 s\)"):
        screened(load_system(system), read_log(real_data("dc-motor-stm32", "pid_rsp.csv"), load_system(system)))
    out = tmp_path / "model.json"
    assert main(["identify", "--system", str(system), str(real_data("dc-motor-stm32", "random_ref_tracking.csv")),
                 "-o", str(out)]) == 0
