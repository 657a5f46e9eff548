"""Each attack primitive changes exactly what it should, and nothing else."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolchain.sim import Attack, sampled, scenario, simulate
from toolchain.sim.scenarios import with_extra

SPEED, PWM = 0x110, 0x120
START, STOP = 4.0, 8.0  # the default window for a 12 s run


def _frames(result, can_id):
    return [f for f in result.frames if f.can_id == can_id]


def _applied_at(result, t_us):
    """PWM on the H-bridge at time t_us (the last actuation before it)."""
    value = 0.0
    for t, pwm in result.actuations:
        if t > t_us:
            break
        value = pwm
    return value


def _window(table):
    return (table.t >= START) & (table.t < STOP)


def _well_inside(table):
    """Samples whose whole window lies inside the attack (the boundary samples see both)."""
    return (table.t >= START + 0.05) & (table.t < STOP - 0.05)


def _well_outside(table):
    return ((table.t < START - 0.05) | (table.t >= STOP + 0.05)) & (table.t > 1.0)


def _applied_after_command(result, table, delay_us=5_000):
    """PWM on the H-bridge a few ms into each sample, once that sample's command has arrived."""
    return np.array([_applied_at(result, int(round(t * 1e6)) + delay_us) for t in table.t])


def test_internal_sensor_bias_scales_the_frames_not_the_plant_input(run, system):
    attacked, nominal = run("S2"), run("nominal")
    table = sampled(attacked).samples
    during = _window(table)
    counts_rpm = table.true_count * 60 / (600 * 0.05)
    np.testing.assert_allclose(table.speed[during], np.round(1.1 * counts_rpm[during], 2), atol=0.005)
    np.testing.assert_allclose(table.speed[~during], counts_rpm[~during])
    first_biased = next(f for f in _frames(attacked, SPEED) if f.t_us >= START * 1e6)
    # at that instant the plant input is what it would have been without the attack
    assert _applied_at(attacked, first_biased.t_us) == _applied_at(nominal, first_biased.t_us)
    before = table.t < START
    nominal_table = sampled(nominal).samples
    np.testing.assert_array_equal(table.pwm[before], nominal_table.pwm[before])
    assert not (table.pwm[during] == nominal_table.pwm[during]).all()
    assert table.true_attack[during].all() and not table.true_attack[~during].any()
    assert set(table.true_label[during]) == {"sensor_output/speed"}


def test_masquerade_raises_the_frame_rate_and_the_consumer_receives_both(run, system):
    attacked = run("S4")
    log = sampled(attacked)
    counts = log.frames_per_sample()
    during, outside = _well_inside(log.samples), _well_outside(log.samples)
    assert (counts.speed[outside] == 1).all()
    assert counts.speed[during].median() == 1 + system.platform.injection_rate
    injected = [f for f in _frames(attacked, SPEED) if f.injected]
    assert injected and all(START * 1e6 <= f.t_us < STOP * 1e6 for f in injected)
    # the controller (triggered by each frame) runs on genuine and injected frames alike
    assert (counts.pwm[during] == counts.speed[during]).all()


@pytest.mark.parametrize("start", [12.48, 7.81, 10.82])
def test_masquerade_starts_at_any_start_time(system, start):
    """A start whose microseconds round-trip below it in floating point (12.48e6 * 1e-6 <
    12.48) once ended the injection chain before the first frame: no attack at all."""
    result = simulate(system, scenario("S8", 20.0, attack_window=(start, start + 2.0)), 20.0, 1)
    injected = [f for f in result.frames if f.injected]
    assert len(injected) >= 2.0 / system.sample_time * system.platform.injection_rate * 0.9
    assert min(f.t_us for f in injected) >= round(start * 1e6)


def test_masquerade_frames_carry_the_biased_last_genuine_value(run, system):
    attacked = run("S8")
    last_genuine = None
    checked = 0
    for f in _frames(attacked, PWM):
        value = f.data[0]
        if f.injected:
            assert value == min(255, round(1.1 * last_genuine))
            checked += 1
        else:
            last_genuine = value
    assert checked > 100
    # the actuator applies every command it receives, the injected ones too
    for f in _frames(attacked, PWM)[::7]:
        assert _applied_at(attacked, f.t_us + 100) == f.data[0]


def test_internal_actuator_attack_is_invisible_on_the_bus(run):
    result = run("S6")
    table = sampled(result).samples
    applied = _applied_after_command(result, table)
    during, outside = _well_inside(table).to_numpy(), _well_outside(table).to_numpy()
    np.testing.assert_array_equal(applied[during], np.clip(np.round(1.1 * table.pwm[during]), 0, 255))
    np.testing.assert_array_equal(applied[outside], table.pwm[outside])


def test_controller_input_attack_leaves_the_bus_speed_genuine(run):
    table = sampled(run("S10")).samples
    nominal = sampled(run("nominal")).samples
    np.testing.assert_allclose(table.speed, table.true_count * 60 / (600 * 0.05))
    during = _window(table)
    assert (table.pwm[during] != nominal.pwm[during]).any()


def test_controller_output_attack_biases_the_command_on_the_bus(run, system):
    from tests.test_testbed import _reference_pid

    table = sampled(run("S12")).samples
    pid = _reference_pid(table.setpoint, table.speed, 2.5, 15.5, 0.01, system.sample_time)
    during = _window(table)
    np.testing.assert_allclose(table.pwm[during], np.clip(np.round(1.1 * pid[during]), 0, 255))
    np.testing.assert_array_equal(table.pwm[~during], pid[~during])
    # the actuator applies what the bus carries
    np.testing.assert_array_equal(_applied_after_command(run("S12"), table), table.pwm)


def test_attacks_and_loads_compose(system):
    base = scenario("S3", 12.0)
    assert base.loads and base.attacks[0].point == "sensor_output"
    both = with_extra(base, attacks=(Attack("masquerade", "pwm", 6.0, 7.0),))
    table = sampled(simulate(system, both, 12.0, 7)).samples
    labels = set(table.true_label)
    assert "sensor_output/speed;masquerade/pwm" in labels and "sensor_output/speed" in labels
    assert table.true_load.max() == pytest.approx(0.4)


def _with_platform(system, **changes):
    return dataclasses.replace(system, platform=dataclasses.replace(system.platform, **changes))


def test_periodic_controller_consumes_only_the_latest_frame(system):
    periodic = _with_platform(system, controller_trigger="periodic_latest")
    log = sampled(simulate(periodic, scenario("S4", 12.0), 12.0, 7))
    counts = log.frames_per_sample()
    during = _window(log.samples)
    assert counts.speed[during].median() == 11 and (counts.pwm[1:] == 1).all()


def test_actuator_rejects_commands_faster_than_its_minimum_interval(system):
    guarded = _with_platform(system, actuator_min_interval=0.04)
    result = simulate(guarded, scenario("S8", 12.0), 12.0, 7)
    times = np.array([t for t, _ in result.actuations])
    assert np.all(np.diff(times) >= 40_000 - 1)
    open_door = simulate(system, scenario("S8", 12.0), 12.0, 7)
    assert np.diff([t for t, _ in open_door.actuations]).min() < 10_000
