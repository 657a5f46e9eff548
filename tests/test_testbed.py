"""The simulated testbed: physics, bus timing, the controller law, and determinism."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolchain.errors import InputError
from toolchain.sim import LoadEpisode, Scenario, TestbedProfile, sampled, simulate
from toolchain.sim.bus import frame_bits
from toolchain.sim.plant import DCMotor, reference_states
from toolchain.sim.testbed import step_profile

REPO = Path(__file__).resolve().parents[1]

SPEED, PWM, CURRENT, SETPOINT = 0x110, 0x120, 0x130, 0x140


def _open_loop(system, pwm_steps, loads=(), duration=20.0, seed=3):
    s = Scenario("step", "open-loop PWM steps", loads=tuple(loads), mode="open_loop", excitation=tuple(pwm_steps))
    return sampled(simulate(system, s, duration, seed)).samples


def test_steady_state_speed_grows_with_pwm_and_matches_the_physics(system):
    steps = [(0.0, 60.0), (5.0, 120.0), (10.0, 180.0), (15.0, 240.0)]
    table = _open_loop(system, steps)
    motor = TestbedProfile.from_system(system).motor
    levels = []
    for start, pwm in steps:
        window = table[(table.t >= start + 3.5) & (table.t < start + 5.0)]
        levels.append(window.speed.mean())
        expected_rpm = motor.steady_state_speed(motor.supply_voltage * pwm / 255) * 60 / (2 * math.pi)
        assert window.speed.mean() == pytest.approx(expected_rpm, rel=0.02)
    assert all(a < b for a, b in zip(levels, levels[1:]))


def test_load_lowers_speed_and_raises_current_open_loop(system):
    free = _open_loop(system, [(0.0, 150.0)], duration=12.0)
    loaded = _open_loop(system, [(0.0, 150.0)], loads=[LoadEpisode(4.0, 12.0, 0.4)], duration=12.0)
    late = free.t >= 9.0
    assert loaded.speed[late].mean() < free.speed[late].mean() - 30  # 0.4 N m: about 45 rpm less
    assert loaded.current[late].mean() > free.current[late].mean() + 0.8  # about 1 A more


def test_closed_loop_compensates_load_with_more_current(run):
    nominal, loaded = sampled(run("nominal")).samples, sampled(run("S1")).samples
    during = (nominal.t > 5) & (nominal.t < 9)
    assert np.abs(loaded.speed[during] - loaded.setpoint[during]).mean() < 5  # PI holds the setpoint
    assert loaded.current[during].mean() > nominal.current[during].mean() + 0.8
    assert loaded.pwm[during].mean() > nominal.pwm[during].mean() + 10


def test_sensor_frames_are_periodic_and_the_command_follows_each_one(run, system):
    result = run("nominal")
    t_speed = np.array([f.t_us for f in result.frames if f.can_id == SPEED])
    assert len(t_speed) == result.samples
    # highest-priority id: queued exactly every 50 ms, never delayed by arbitration; the logged
    # end-of-frame time varies only by the few stuff bits the content adds (2 us each at 500 kbit/s)
    assert np.all(np.abs(np.diff(t_speed) - 50_000) <= 20)
    t_pwm = np.array([f.t_us for f in result.frames if f.can_id == PWM])
    lag = t_pwm - t_speed
    compute = TestbedProfile.from_system(system).controller_compute_us
    assert np.all(lag > compute) and np.all(lag < compute + 1000)  # compute time plus one frame or two
    # frames queued together at the sample instant go out by priority: speed first, then current
    first = [f.can_id for f in result.frames[:3]]
    assert first.index(SPEED) < first.index(CURRENT)


def test_frame_bits_known_vector_and_stuffing_bounds():
    # id 0, no data: SOF + 18 zero bits + CRC 0 = 34 zeros -> 6 stuff bits; + 13 fixed bits
    assert frame_bits(0x000, b"") == 34 + 6 + 1 + 2 + 7 + 3


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
def test_frame_bits_stay_within_the_stuffing_bounds(can_id, data):
    unstuffed = 34 + 8 * len(data) + 13
    worst = (34 + 8 * len(data) - 1) // 4
    assert unstuffed <= frame_bits(can_id, data) <= unstuffed + worst


def _reference_pid(setpoint, speed, kp, ki, kb, ts, lo=0, hi=255):
    """The controller law as documented, run on what was on the bus."""
    integral, last_v, out = 0.0, 0.0, []
    for r, y in zip(setpoint, speed):
        e = r - y
        integral += ts * (ki * e + kb * (min(max(last_v, lo), hi) - last_v))
        v = kp * e + integral
        last_v = v
        out.append(math.floor(min(max(v, lo), hi) + 0.5))
    return np.array(out, dtype=float)


def test_controller_is_the_documented_pid_with_anti_windup(run, system):
    table = sampled(run("nominal")).samples
    p = TestbedProfile.from_system(system)
    assert (p.kp, p.ki, p.kd, p.kb) == (2.5, 15.5, 0.0, 0.01)
    expected = _reference_pid(table.setpoint, table.speed, p.kp, p.ki, p.kb, system.sample_time)
    np.testing.assert_array_equal(table.pwm.to_numpy(), expected)
    assert (table.pwm == 255).any(), "the start-up transient should saturate (anti-windup exercised)"


def test_speed_is_the_encoder_count_quantized_to_600_ppr(run):
    table = sampled(run("nominal")).samples
    np.testing.assert_allclose(table.speed, table.true_count * 60 / (600 * 0.05))
    # the count averages over the period; the shaft speed is taken at its end
    error = np.abs(table.speed - table.true_speed)[table.t > 2]
    assert error.median() < 2.0 and error.max() < 12


def test_same_seed_same_run_other_seed_other_noise(run, system):
    a, b = run("nominal", seed=5), simulate(system, run("nominal", seed=5).scenario, 12.0, 5)
    assert [(f.t_us, f.can_id, f.data) for f in a.frames] == [(f.t_us, f.can_id, f.data) for f in b.frames]
    c = run("nominal", seed=6)
    assert [f.data for f in a.frames] != [f.data for f in c.frames]


def test_step_profile():
    np.testing.assert_array_equal(step_profile(((0.0, 1.0), (0.1, 2.0)), 4, 0.05), [1, 1, 2, 2])


def test_identified_models_are_close_to_the_papers(system):
    """The design notes' claim (docs/simulation.md): an output-error fit of the open-loop reference log lands near the
    paper's models (speed a = 0.91, b = 0.095; current poles near 0.94 and 0.68)."""
    from pathlib import Path

    from scipy.optimize import least_squares
    from scipy.signal import lfilter

    from toolchain.logs import read_log

    path = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor" / "openloop.csv"
    table = read_log(path, system, require=["speed", "pwm", "current"]).samples.iloc[:3000]
    u, y, i = table.pwm.to_numpy(), table.speed.to_numpy(), table.current.to_numpy()
    fit = least_squares(lambda th: lfilter([0, th[1]], [1, -th[0]], u)[50:] - y[50:], [0.8, 0.1], bounds=([0, -1], [0.999, 1])).x
    assert fit[0] == pytest.approx(0.91, abs=0.005) and fit[1] == pytest.approx(0.095, abs=0.003)
    cur = least_squares(lambda th: lfilter([0, th[2], th[3]], [1, -th[0], -th[1]], u)[50:] - i[50:],
                        [1.6, -0.63, 0.01, -0.01], bounds=([0, -0.99, -1, -1], [2, 0, 1, 1])).x
    poles = sorted(np.roots([1, -cur[0], -cur[1]]).real)
    assert poles[0] == pytest.approx(0.688, abs=0.02) and poles[1] == pytest.approx(0.905, abs=0.02)


@settings(max_examples=15, deadline=None)
@given(changes=st.lists(st.tuples(st.integers(0, 200_000), st.integers(0, 255)), min_size=1, max_size=12),
       reads=st.lists(st.integers(0, 200_000), min_size=1, max_size=12), seed=st.integers(0, 2 ** 31))
def test_modal_plant_matches_stepwise_matrix_exponentials(changes, reads, seed, system):
    """The lazily evaluated plant (modal form, torque response filtered ahead of time) gives the
    state a step-by-step exact ZOH integration gives, at any read times and duty changes."""
    profile = TestbedProfile.from_system(system)
    step = profile.step_us
    rng = np.random.default_rng(seed)
    torque = 0.4 * (np.arange(201) > 50) + 0.05 * rng.standard_normal(201)
    changes = sorted(changes)
    volts = [(t, profile.motor.supply_voltage / 255.0 * pwm) for t, pwm in changes]
    reads = sorted(reads)
    motor = DCMotor(profile.motor, step, torque)
    events = sorted([(t, 0, v) for t, v in volts] + [(t, 1, None) for t in reads], key=lambda e: e[:2])
    got = []
    for t, kind, v in events:
        if kind == 0:
            motor.set_voltage(t, v)
        else:
            got.append(motor.state(t))
    want = reference_states(profile.motor, step, torque, volts, reads)
    scale = np.abs(want).max(axis=0) + 1e-3
    assert np.all(np.abs(np.array(got) - want) <= 1e-9 * scale)


def test_load_profile_ramps_like_its_definition():
    ep = LoadEpisode(1.0, 3.0, 0.4, ramp=0.5)
    t = np.array([0.99, 1.0, 1.25, 1.5, 2.0, 3.0, 3.25, 3.5, 4.0])
    assert np.allclose(ep.at(t), [0, 0, 0.2, 0.4, 0.4, 0.4, 0.2, 0, 0])
    assert Scenario("x", "x", loads=(ep, ep)).load_torque(t)[2] == pytest.approx(0.4)


# --- the ECUs' clocks ----------------------------------------------------------------------

def _speed_frame_times(system, seconds: float = 60.0, seed: int = 4) -> np.ndarray:
    from toolchain.sim import scenario
    result = simulate(system, scenario("nominal", seconds, system=system), seconds, seed)
    return np.array([f.t_us for f in result.frames if f.can_id == system.signals["speed"].can_id])


def test_the_realistic_clocks_drift_jitter_and_lose_frames_as_profiled():
    from toolchain.sim.testbed import with_clocks
    from toolchain.system import load_system
    ideal, real = load_system("dc_motor"), with_clocks(load_system("dc_motor"), "realistic")
    clock = TestbedProfile.from_system(real).clocks["speed_sensor"]
    t_ideal, t_real = _speed_frame_times(ideal), _speed_frame_times(real)
    assert np.ptp(np.diff(t_ideal)) < 200  # only the bus's arbitration moves an ideal sensor's frames
    n = np.round((t_real - t_real[0]) / 50_000)  # the tick each frame came from (a lost one leaves a gap)
    slope = np.polyfit(n, t_real, 1)[0]  # the sensor's period, on its drifting clock
    assert slope == pytest.approx(50_000 * (1 + clock.ppm * 1e-6), abs=2.0)
    assert np.ptp(np.diff(t_real)) > clock.jitter_us  # send jitter between frames
    from dataclasses import replace
    lossy = replace(ideal, simulator=dict(ideal.simulator, clocks={"speed_sensor": {"loss": 0.05}}))
    lost = 1 - len(_speed_frame_times(lossy)) / len(t_ideal)
    assert 0.03 < lost < 0.07, lost  # 5 % of its frames lost on the bus
    with pytest.raises(InputError, match="no clock profile 'lunar'"):
        with_clocks(ideal, "lunar")


def test_a_clock_beyond_1000_ppm_is_refused_naming_the_key(tmp_path):
    from toolchain.sim.testbed import with_clocks
    from toolchain.system import load_system
    text = (REPO / "datasets" / "dc_motor" / "system.toml").read_text()
    text = text.replace("speed_sensor = { ppm = 85.0,", "speed_sensor = { ppm = 5000.0,")
    (tmp_path / "system.toml").write_text(text)
    for f in (REPO / "datasets" / "dc_motor").glob("*.dbc"):
        (tmp_path / f.name).write_text(f.read_text())
    system = with_clocks(load_system(tmp_path / "system.toml"), "realistic")
    with pytest.raises(InputError) as err:
        TestbedProfile.from_system(system)
    assert err.value.place == "simulator.clock_profiles.realistic.speed_sensor.ppm"
    assert "within +-1000" in err.value.problem


def test_the_batch_testbed_leaves_realistic_clocks_to_the_event_testbed():
    from toolchain.sim import scenario
    from toolchain.sim.batch import BatchTestbed, Unsupported
    from toolchain.sim.testbed import with_clocks
    from toolchain.system import load_system
    system = with_clocks(load_system("dc_motor"), "realistic")
    with pytest.raises(Unsupported, match="ideal clocks"):
        BatchTestbed(system, [scenario("nominal", 5.0, system=system)], 5.0, [1])
