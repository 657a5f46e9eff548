"""bench/check.py lists the figures of the last `make bench` that miss their goals, and
bench/measurements.py gathers every bench's figures into docs/measurements.md."""

from __future__ import annotations

import importlib
import sys

import pytest

from tests.conftest import REPO


@pytest.fixture
def bench(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    for name in ("figures", "measurements", "check"):
        sys.modules.pop(name, None)
    figures = importlib.import_module("figures")
    monkeypatch.setattr(figures, "OUT", tmp_path)
    measurements, check = importlib.import_module("measurements"), importlib.import_module("check")
    monkeypatch.setattr(measurements, "OUT", tmp_path / "measurements.md")
    monkeypatch.setattr(measurements, "EXPECTED", ("identify", "reader"))
    monkeypatch.setattr(check, "EXPECTED", ("identify", "reader"))
    yield figures, measurements, check
    for name in ("figures", "measurements", "check"):
        sys.modules.pop(name, None)


def test_check_lists_the_figures_that_miss_their_goals_and_the_benches_not_run(bench, capsys):
    figures, measurements, check = bench
    figures.write("identify", "Identification", [figures.at_most("time", 2.4, 2.0, "s", "SIPPY 30 s"),
                                                 figures.at_least("speed-up", 12.0, 10.0, "x")], 0.1, 0.9)
    assert check.main() == 1
    out = capsys.readouterr().out
    assert "identify: time: 2.4 s, goal <= 2 s" in out and "reader: not run" in out and "speed-up" not in out
    figures.write("identify", "Identification", [figures.at_most("time", 1.8, 2.0, "s")], 0.1, 0.9)
    figures.write("reader", "Reading", [figures.Figure("rate", 1000.0, "k frames/s")], 0.1, 0.9)
    assert check.main() == 0
    measurements.main()
    text = (figures.OUT / "measurements.md").read_text()
    assert "| time | 1.8 s |  | <= 2 s | yes |" in text and "Machine quiet: load average 0.10 before" in text
