"""bench/check.py lists the figures of the last `make bench` that miss their goals, and
bench/measurements.py gathers every bench's figures into docs/measurements.md."""

from __future__ import annotations

import importlib
import sys

import pytest

from tests.conftest import REPO

# snapshots around a run of 10 s: 9.5 s of the bench's own CPU, 0.5 s of the others'
QUIET_RUN = ((0.1, 100.0, 5.0, 0.0), (0.9, 110.0, 14.5, 10.0))


def _quiet(figures):
    return [figures.Load(*snapshot) for snapshot in QUIET_RUN]


@pytest.fixture
def bench(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    for name in ("machine", "figures", "measurements", "check"):
        sys.modules.pop(name, None)
    figures = importlib.import_module("figures")
    monkeypatch.setattr(figures, "OUT", tmp_path)
    measurements, check = importlib.import_module("measurements"), importlib.import_module("check")
    monkeypatch.setattr(measurements, "OUT", tmp_path / "measurements.md")
    monkeypatch.setattr(measurements, "EXPECTED", ("identify", "reader"))
    monkeypatch.setattr(check, "EXPECTED", ("identify", "reader"))
    yield figures, measurements, check
    for name in ("machine", "figures", "measurements", "check"):
        sys.modules.pop(name, None)


def test_check_lists_the_figures_that_miss_their_goals_and_the_benches_not_run(bench, capsys):
    figures, measurements, check = bench
    figures.write("identify", "Identification", [figures.at_most("time", 2.4, 2.0, "s", "SIPPY 30 s"),
                                                 figures.at_least("speed-up", 12.0, 10.0, "x")], *_quiet(figures))
    assert check.main() == 1
    out = capsys.readouterr().out
    assert "identify: time: 2.4 s, goal <= 2 s" in out and "reader: not run" in out and "speed-up" not in out
    figures.write("identify", "Identification", [figures.at_most("time", 1.8, 2.0, "s")], *_quiet(figures))
    figures.write("reader", "Reading", [figures.Figure("rate", 1000.0, "k frames/s")], *_quiet(figures))
    assert check.main() == 0
    measurements.main()
    text = (figures.OUT / "measurements.md").read_text()
    assert "| time | 1.8 s |  | <= 2 s | yes |" in text
    assert "Machine quiet: other processes 0.05 cores over the run (load average 0.10 before" in text


def test_a_run_is_loaded_when_other_processes_ran_whatever_the_load_average(bench):
    """The load average trails by a minute: a bench started right after another inherits its
    load, and one that runs beside another may start below 0.5. Quiet is judged from the CPU
    time the other processes spent over the run."""
    machine = importlib.import_module("machine")
    after_busy = machine.Load(1.9, 110.0, 14.5, 10.0)  # the previous bench's load average, no one else's CPU
    assert machine.load_note(machine.Load(2.0, 100.0, 5.0, 0.0), after_busy).startswith("quiet: other processes 0.05")
    beside = machine.Load(0.3, 125.0, 14.5, 10.0)  # 15 s of another process's CPU in 10 s
    assert machine.load_note(machine.Load(0.1, 100.0, 5.0, 0.0), beside).startswith("loaded: other processes 1.55")


def test_a_machine_that_ran_slower_is_told_by_its_speed_probe(bench, capsys):
    """A host can run this VM slower with nothing else on it (neither the load average nor the
    other processes' CPU time shows it): a run whose speed probe changed over it is loaded, and
    check names the runs whose probe is slower than the fastest run's."""
    figures, _, check = bench
    machine = importlib.import_module("machine")
    assert machine.probe_s() > 0
    (before, after), probe = _quiet(figures), lambda load, s: machine.Load(*QUIET_RUN[load], s)
    assert machine.load_note(probe(0, 0.08), probe(1, 0.09)).startswith("quiet: other processes 0.05")
    slowed = machine.load_note(probe(0, 0.08), probe(1, 0.12))
    assert slowed.startswith("loaded: other processes 0.05") and "speed probe 0.080 s before, 0.120 s after" in slowed
    figures.write("identify", "Identification", [figures.at_most("time", 1.8, 2.0, "s")], probe(0, 0.08), probe(1, 0.08))
    figures.write("reader", "Reading", [figures.Figure("rate", 1000.0, "k frames/s")], probe(0, 0.13), probe(1, 0.13))
    assert check.main() == 0  # a slowed run is told, not a missed goal
    out = capsys.readouterr().out
    assert "reader: measured on a machine 1.62x slower than the fastest run's (speed probe 0.130 s against 0.080 s)" in out
    assert "identify: measured" not in out
    figures.write("reader", "Reading", [figures.Figure("rate", 1000.0, "k frames/s")], before, after)  # no probe taken
    assert "measured on a machine" not in (check.main(), capsys.readouterr().out)[1]
