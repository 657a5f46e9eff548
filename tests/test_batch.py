"""sim/batch.py: many runs in lockstep give the event simulator's logs, bit for bit, or refuse."""

from __future__ import annotations

import json
from dataclasses import replace

import pandas as pd
import pytest

from toolchain.localize import montecarlo
from toolchain.localize.montecarlo import MIN_BATCH, SCENARIOS, Evaluator, batches, plan
from toolchain.sim import Attack, sampled, scenario, simulate
from toolchain.sim.batch import Unsupported, attack_kind, supports, takes_unattacked
from toolchain.sim.many import simulate_batch
from toolchain.system import load_system, with_platform

from .conftest import REPO

CAL, MODEL = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
DURATION = 30.0


@pytest.fixture(scope="module")
def evaluator():
    return Evaluator("dc_motor", CAL, MODEL)


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_equals_the_event_simulator(evaluator, name):
    """Windows, magnitudes, loads and seeds differ between the runs of a batch, as in a campaign;
    each run's samples and ground truth equal the event simulator's exactly."""
    specs = plan(3, 17, (name,), DURATION, evaluator.system)
    scenarios = [evaluator.scenario_of(s) for s in specs]
    logs = simulate_batch(evaluator.system, scenarios, DURATION, [s.seed for s in specs])
    for spec, scen, log in zip(specs, scenarios, logs):
        reference = sampled(simulate(evaluator.system, scen, DURATION, spec.seed))
        pd.testing.assert_frame_equal(log.samples, reference.samples, check_exact=True)
        assert log.t0 == reference.t0


PLATFORMS = [(f"controller_trigger={trigger}", f"actuator_apply={apply}", f"ids_sample={sample}")
             for trigger in ("each_frame", "periodic_latest") for apply in ("each_frame", "latest")
             for sample in ("last", "first")]


@pytest.mark.parametrize("platform", PLATFORMS[1:], ids=lambda p: ",".join(v.split("=")[1] for v in p))
def test_every_platform_semantics_equals_the_event_simulator(platform):
    """How the ECUs consume duplicated frames decides what a masquerade does: each combination,
    on the masquerades and an internal attack under load, equals the event simulator."""
    system = with_platform(load_system("dc_motor"), list(platform))
    for name in ("S4", "S9", "S13"):
        scen = scenario(name, 20.0, attack_window=(7.0, 13.0), system=system)
        other = scenario(name, 20.0, attack_window=(8.5, 12.0), magnitude=0.13, system=system)
        logs = simulate_batch(system, [scen, other], 20.0, [1, 2])
        for s, seed, log in zip((scen, other), (1, 2), logs):
            reference = sampled(simulate(system, s, 20.0, seed)).samples
            pd.testing.assert_frame_equal(log.samples, reference, check_exact=True)


def test_records_are_those_of_runs_one_by_one(evaluator, monkeypatch):
    simulated = []
    monkeypatch.setattr(montecarlo, "simulate_batch", lambda *a: simulated.append(len(a[1])) or simulate_batch(*a))
    specs = plan(MIN_BATCH, 5, ("S1", "S4", "S9", "S12"), 20.0, evaluator.system)
    batched = [r for chunk in batches(specs) for r in evaluator.batch(chunk)]
    assert simulated == [MIN_BATCH] * 4  # every scenario went through the batch
    assert json.dumps(batched) == json.dumps([evaluator(s) for s in specs])


def test_batches_keep_one_scenario_and_feed_every_job():
    specs = plan(10, 1, ("S2", "S3"), 20.0)
    chunks = batches(specs, jobs=2)
    assert [len(c) for c in chunks] == [10, 10]
    assert all(len({s.scenario for s in c}) == 1 for c in chunks)
    assert [s for c in chunks for s in c] == specs
    assert [len(c) for c in batches(plan(250, 1, ("S2",), 20.0), jobs=2)] == [84, 83, 83]
    assert [len(c) for c in batches(plan(40, 1, ("S2",), 20.0), jobs=2)] == [20, 20]
    assert [len(c) for c in batches(plan(12, 1, ("S2",), 20.0), jobs=2)] == [12]  # halves would go one by one


def test_unattacked_runs_join_the_batch_of_a_bias_before_them():
    """On their own calendars (takes_unattacked) S1's runs go with a bias's, not a masquerade's;
    the lockstep keeps every scenario's kind apart."""
    system = load_system("dc_motor")
    kind = lambda spec: attack_kind(scenario(spec.scenario, spec.duration, system=system))  # noqa: E731
    specs = plan(10, 1, ("S12", "S1", "S4", "S1"), 20.0)
    joined = batches(specs, 1, 100, kind, takes_unattacked)
    assert [sorted({s.scenario for s in c}) for c in joined] == [["S1", "S12"], ["S4"], ["S1"]]
    assert [s for c in joined for s in c] == specs
    assert len(batches(specs, 1, 100, kind)) == 4
    with pytest.raises(Unsupported, match="one kind"):
        simulate_batch(system, [scenario(s.scenario, 20.0, system=system) for s in joined[0][8:12]], 20.0, [0] * 4)


def test_a_platform_the_batch_does_not_replay_falls_back():
    """A minimum command interval is simulated one by one, with the same records."""
    system = with_platform(load_system("dc_motor"), ["actuator_min_interval=0.01"])
    assert "minimum" in supports(system, scenario("S8", 20.0, system=system))
    with pytest.raises(Unsupported):
        simulate_batch(system, [scenario("S8", 20.0, system=system)], 20.0, [0])
    ev = Evaluator("dc_motor", CAL, MODEL, ("actuator_min_interval=0.01",))
    specs = plan(MIN_BATCH, 2, ("S8",), 10.0, ev.system)
    assert ev.batch(specs) == [ev(s) for s in specs]


def test_timing_outside_the_replayed_sequence_is_refused():
    system = load_system("dc_motor")
    base = scenario("S4", 20.0, attack_window=(7.0, 13.0), system=system)
    off_grid = replace(base, attacks=(replace(base.attacks[0], start=7.0025),))  # between injection slots
    with pytest.raises(Unsupported, match="grid"):
        simulate_batch(system, [off_grid], 20.0, [0])
    two = replace(base, attacks=base.attacks + (Attack("sensor_output", "speed", 8.0, 9.0),))
    with pytest.raises(Unsupported, match="one attack"):
        simulate_batch(system, [two], 20.0, [0])
    with pytest.raises(Unsupported, match="one kind"):
        simulate_batch(system, [base, scenario("S2", 20.0, system=system)], 20.0, [0, 1])


def test_localize_says_how_its_runs_were_simulated(tmp_path, capsys, monkeypatch):
    from toolchain.cli import main

    monkeypatch.chdir(REPO)
    assert main(["localize", "--runs", str(MIN_BATCH), "--sensitivity-runs", "0", "-o", str(tmp_path / "a.json")]) == 0
    assert "runs/s on 1 process, in lockstep batches)" in capsys.readouterr().out
    assert main(["localize", "--runs", "2", "--sensitivity-runs", "0", "--platform", "actuator_min_interval=0.01",
                 "-o", str(tmp_path / "b.json")]) == 0
    assert "one by one: the batch does not model the actuator's minimum command interval" in capsys.readouterr().out
