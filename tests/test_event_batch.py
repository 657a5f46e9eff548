"""sim/event_batch.py: runs on drifting, jittered, lossy clocks, each on its own calendar, give
the event simulator's logs bit for bit, or refuse."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from toolchain.can_codec import SignalCodec
from toolchain.localize.montecarlo import SCENARIOS, Evaluator, plan
from toolchain.sim import sampled, scenario, simulate
from toolchain.sim.batch import SignalQuantizer, Unsupported
from toolchain.sim.event_batch import MIN_RUNS, EventBatch, FramesByRaw
from toolchain.sim.many import simulate_batch
from toolchain.sim.testbed import SEND_DRAW_BLOCK, EcuClock, SendDraws, with_clocks
from toolchain.system import load_system, with_platform

from .conftest import REPO

CAL, MODEL = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
DURATION = 12.0


def _same_as_the_event_simulator(system, scenarios, seeds, duration=DURATION):
    logs = EventBatch(system, scenarios, duration, seeds).run()
    for scen, seed, log in zip(scenarios, seeds, logs):
        reference = sampled(simulate(system, scen, duration, seed))
        pd.testing.assert_frame_equal(log.samples, reference.samples, check_exact=True)
        pd.testing.assert_frame_equal(log.missing, reference.missing, check_exact=True)
        assert log.t0 == reference.t0


@pytest.fixture(scope="module")
def evaluator():
    return Evaluator("dc_motor", CAL, MODEL, clocks="realistic")


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_on_realistic_clocks_equals_the_event_simulator(evaluator, name):
    """Windows, magnitudes, loads and seeds differ between the runs, as in a campaign."""
    specs = plan(3, 23, (name,), DURATION, evaluator.system)
    _same_as_the_event_simulator(evaluator.system, [evaluator.scenario_of(s) for s in specs], [s.seed for s in specs])


def _rough_clocks(system):
    """Clocks far rougher than the realistic profile's: frames meet on the bus in every period,
    one in twenty is lost, the setpoint crosses the sensors' instants within seconds."""
    rough = {"speed_sensor": {"ppm": 900.0, "jitter_us": 9000, "loss": 0.05},
             "current_sensor": {"ppm": -800.0, "jitter_us": 9000, "loss": 0.05},
             "supervisor": {"ppm": 1000.0, "jitter_us": 12000, "loss": 0.05},
             "controller": {"ppm": 0.0, "jitter_us": 3000, "loss": 0.05}}
    return with_clocks(_with_profile(system, "rough", rough), "rough")


def _with_profile(system, name, clocks):
    from dataclasses import replace
    profiles = dict(system.simulator.get("clock_profiles", {}), **{name: clocks})
    return replace(system, simulator=dict(system.simulator, clock_profiles=profiles))


@pytest.mark.parametrize("name", ["nominal", "S4", "S8", "S13"])
def test_rough_clocks_and_ties_equal_the_event_simulator(name):
    """Contention, lost frames (the anchor's too) and same-microsecond events, in every run."""
    system = _rough_clocks(load_system("dc_motor"))
    scens = [scenario(name, DURATION, attack_window=(4.0, 8.0), system=system),
             scenario(name, DURATION, attack_window=(5.0, 7.5), magnitude=0.13, system=system)]
    _same_as_the_event_simulator(system, scens, [3, 4])


def test_runs_without_an_attack_beside_a_bias_equal_the_event_simulator(evaluator):
    """An unattacked run (S1) shares a bias's batch, its window never opening; a masquerade's
    injections are every run's events, so its batch refuses them."""
    system = evaluator.system
    nominal = scenario("S1", DURATION, system=system)
    bias = scenario("S13", DURATION, attack_window=(4.0, 8.0), system=system)
    _same_as_the_event_simulator(system, [bias, nominal, bias, nominal], [1, 2, 3, 4])
    masquerade = scenario("S4", DURATION, attack_window=(4.0, 8.0), system=system)
    with pytest.raises(Unsupported, match="one kind"):
        EventBatch(system, [masquerade, nominal], DURATION, [1, 2])
    with pytest.raises(Unsupported, match="one kind"):
        EventBatch(system, [bias, nominal, scenario("S2", DURATION, system=system)], DURATION, [1, 2, 3])


def test_ideal_clocks_on_their_own_calendars_equal_the_event_simulator():
    system = load_system("dc_motor")
    _same_as_the_event_simulator(system, [scenario("S8", DURATION, attack_window=(4.0, 8.0), system=system)] * 2, [5, 6])


def test_simulate_batch_takes_realistic_clocks_to_the_event_batch_or_one_by_one():
    system = with_clocks(load_system("dc_motor"), "realistic")
    scen = scenario("S3", 5.0, system=system)
    logs = simulate_batch(system, [scen] * MIN_RUNS, 5.0, list(range(MIN_RUNS)))
    reference = sampled(simulate(system, scen, 5.0, MIN_RUNS - 1))
    pd.testing.assert_frame_equal(logs[-1].samples, reference.samples, check_exact=True)
    with pytest.raises(Unsupported, match=f"fewer than {MIN_RUNS} runs"):
        simulate_batch(system, [scen] * 2, 5.0, [0, 1])
    timer = with_platform(system, ["controller_trigger=periodic_latest"])
    with pytest.raises(Unsupported, match="act on each frame"):
        simulate_batch(timer, [scenario("S3", 5.0, system=timer)] * MIN_RUNS, 5.0, list(range(MIN_RUNS)))


def test_a_send_gets_its_draws_by_its_number_whatever_else_happens():
    clock = EcuClock(ppm=0.0, jitter_us=800, loss=0.3)
    one = SendDraws(clock, np.random.default_rng(7))
    pairs = [one.next() for _ in range(SEND_DRAW_BLOCK + 5)]
    blocks = SendDraws(clock, np.random.default_rng(7))
    lost, jitter = (np.concatenate(x) for x in zip(blocks.block(), blocks.block()))
    assert pairs == list(zip(lost[:len(pairs)].tolist(), jitter[:len(pairs)].tolist()))
    assert 0.25 < np.mean(lost) < 0.35 and jitter.min() == 0 and jitter.max() == 800


def test_frames_by_raw_field_equal_the_codec_value_by_value():
    """The event batch looks a frame up by its raw field; the codec encodes each value."""
    system = load_system("dc_motor")
    codec = SignalCodec(system)
    rng = np.random.default_rng(0)
    for name in system.signals:
        lo, hi = codec.limits(name)
        values = np.concatenate([rng.uniform(lo - 5, hi + 5, 2000), codec.value_of(name, rng.integers(0, 400, 200)),
                                 np.round(rng.uniform(lo, hi, 200)) + 0.5])
        fast, slow = FramesByRaw(codec, name)(values), SignalQuantizer(codec, name)(values)
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])
