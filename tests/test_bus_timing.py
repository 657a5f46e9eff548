"""Real bus timing: the frame clock (toolchain.frameclock) on logs whose ECU clocks drift, whose
frames jitter and get lost, and whose timestamps are epoch seconds. The generated ids_on_frame,
FrameSampler and the batch reader form the same samples, sample for sample, and a nominal log
stays quiet through all of it."""

from __future__ import annotations

import random

import numpy as np
import pytest

from tests.test_hostile import PWM, SPEED, _nominal_frames, _python_outputs, hosts  # noqa: F401 (fixture)
from toolchain.logs import read_log
from toolchain.runtime import FrameSampler
from toolchain.system import load_system

CURRENT, SETPOINT = 0x130, 0x140
PERIOD_US = 50_000


def _retimed(frames, ppm: dict[int, float] | None = None, jitter: dict[int, float] | None = None,
             loss: float = 0.0, offset_us: int = 0, seed: int = 0, shift_us: dict[int, int] | None = None):
    """Frames as ECUs with their own clocks send them: `ppm` per id (drift against the logger),
    `jitter` per id (uniform, +- that fraction of a period per frame, so twice that between
    frames), `shift_us` per id (a constant delay), `loss` the share of frames lost, timestamps moved
    by `offset_us`; in arrival order."""
    rng = random.Random(seed)
    ppm, jitter, shift_us = ppm or {}, jitter or {}, shift_us or {}
    t0 = frames[0][2]
    out = []
    for key, data, t in frames:
        if loss and rng.random() < loss:
            continue
        t = t0 + (t - t0) * (1.0 + ppm.get(key, 0.0) * 1e-6) + rng.uniform(-1, 1) * jitter.get(key, 0.0) * PERIOD_US
        out.append((key, data, int(round(t)) + offset_us + shift_us.get(key, 0)))
    out.sort(key=lambda f: f[2])
    return out


ALL = (SPEED, PWM, CURRENT, SETPOINT)
TIMING_CASES = {
    "anchor jitter +-50 % between frames": lambda f: _retimed(f, jitter={SPEED: 0.25, CURRENT: 0.02, SETPOINT: 0.02}),
    "every ECU +1000 ppm": lambda f: _retimed(f, ppm={k: 1000.0 for k in ALL}),
    "every ECU -1000 ppm": lambda f: _retimed(f, ppm={k: -1000.0 for k in ALL}),
    "sensor +1000 ppm, supervisor and current -1000 ppm": lambda f: _retimed(
        f, ppm={SPEED: 1000.0, PWM: 1000.0, CURRENT: -1000.0, SETPOINT: -1000.0}),
    "drift, jitter and epoch time": lambda f: _retimed(f, ppm={k: 700.0 for k in ALL}, jitter={SPEED: 0.2},
                                                       offset_us=1_734_000_000 * 10 ** 6),
    "2 % of frames lost": lambda f: _retimed(f, loss=0.02, seed=3),
    "lost frames with drift and jitter": lambda f: _retimed(f, ppm={k: -800.0 for k in ALL}, jitter={SPEED: 0.15},
                                                            loss=0.01, seed=5),
    # a supervisor whose frames come between the sensor frame and the command (logged 5 ms ahead
    # of the sensor frame, moved 5.15 ms on): at a step the controller may or may not have read it
    "setpoint between the sensor frame and the command": lambda f: _retimed(f, shift_us={SETPOINT: 5_150}),
}


@pytest.mark.parametrize("numeric", ["float", "fixed"])
@pytest.mark.parametrize("case", list(TIMING_CASES))
def test_the_c_samples_real_bus_timing_as_python_does(case, numeric, hosts):  # noqa: F811
    from toolchain.codegen import harness as ids_c
    frames = TIMING_CASES[case](_nominal_frames())
    c = ids_c.run_host(hosts[numeric], ids_c.frame_records(frames), 4)
    py, sampler = _python_outputs(frames, numeric)
    assert np.array_equal(c.steps, [s for s, _ in py]), f"{case}: the samples differ"
    stepped = [i for i in range(len(py)) if py[i][1] is not None and (i == 0 or py[i][0] != py[i - 1][0])]
    for name, got, want in (("flags", c.flags, [py[i][1].flags for i in stepped]),
                            ("status", c.status & 0x0F, [py[i][1].status for i in stepped])):
        assert np.array_equal(np.asarray(got)[stepped], want), f"{case} {numeric}: {name} differ"
    powers = np.array([py[i][1].power for i in stepped], np.float32 if numeric == "float" else np.int32)
    assert (c.power[stepped].view(np.uint32) == powers.view(np.uint32)).all(), f"{case}: powers differ"
    report = sampler.report()
    assert report["restarts"] == 0, report
    assert c.steps[-1] >= 395, "a sample per period, whatever the clocks"  # 20 s at 50 ms
    if "lost" in case:
        assert report["missing_samples"] > 0, report
    elif "jitter" in case:  # the first frame sets the phase alone: an early frame next may miss its window
        assert report["missing_samples"] <= 0.01 * c.steps[-1], report
    else:
        assert report["missing_samples"] == 0, report


# Retiming a log moves its frames, not its values: ECUs that drift apart give a log whose values
# keep the ideal clocks' causality under the new times (a setpoint that arrives before the sample
# it was sent for, a current ahead of its PWM). That is what a replay or a delay attack looks
# like, and the IDS rightly alarms: quiet is asserted where the clocks drift together.
QUIET = [c for c in TIMING_CASES if "supervisor" not in c]
# A known weakness of the IDS's start, measured (docs/detectors.md): the context model starts at
# its equilibrium for the first PWM, which is right for a boot while the motor runs and wrong for
# this log's boot at rest with the PWM at 255. Its context then reads "load" for the model's
# settling time, and with the anchor jittering +-50 % the speed loop alarms once at sample 8.
START_AT_REST_WITH_JITTER = "anchor jitter +-50 % between frames"
QUIET = [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason="the context model's start at a boot at rest "
                                                                      "(docs/detectors.md)"))
         if c == START_AT_REST_WITH_JITTER else c for c in QUIET]
@pytest.mark.parametrize("numeric", ["float", "fixed"])
@pytest.mark.parametrize("case", QUIET)
def test_a_nominal_log_stays_quiet_whatever_the_clocks(case, numeric):
    frames = TIMING_CASES[case](_nominal_frames())
    py, _ = _python_outputs(frames, numeric)
    alarms = [o.sample for _, o in py if o is not None and o.flags & 0x0F]
    assert not alarms, f"{case}: alarms at samples {sorted(set(alarms))[:5]}"


def _write_candump(frames, path) -> None:
    path.write_text("".join(f"({t / 1e6:.6f}) can0 {k:03X}#{d.hex().upper()}\n" for k, d, t in frames))


@pytest.mark.parametrize("case", list(TIMING_CASES))
def test_the_log_reader_forms_the_samplers_samples(case, tmp_path):
    """decode / identify / calibrate read a log in one batch; detect and the ECU sample it frame
    by frame: the same windows, the same values, the same missing samples."""
    system = load_system("dc_motor")
    frames = TIMING_CASES[case](_nominal_frames())
    path = tmp_path / "timed.log"
    _write_candump(frames, path)
    log = read_log(path, system)
    sampler = FrameSampler(system)
    samples = [s for k, d, t in frames for s in sampler.on_frame(k, d, t / 1e6)] + sampler.flush()
    names = list(system.signals)
    ours = np.array([[s.values[n] for n in names] for s in samples])  # NaN: no frame of it in the window
    table = log.samples[names].to_numpy(float)
    marked = np.where(log.missing[names].to_numpy(), np.nan, table)  # the reader holds what it marks
    n = len(table)
    assert len(ours) in (n, n + 1), (len(ours), n)  # the sampler may close one window past the last anchor frame
    assert np.array_equal(marked, ours[:n], equal_nan=True), f"{case}: the samples differ"
    assert log.missing[system.roles.sample_anchor].sum() == sampler.report()["missing_samples"] - (len(ours) - n)


def test_a_setpoint_step_the_controller_may_not_have_read_is_missing(tmp_path):
    """A setpoint frame between the sensor frame (the controller computes on it) and the command:
    the bus does not say whether the controller read it. At a step the sample's setpoint is
    missing (the loops that read it coast, the value held), the next sample has the new value;
    a frame that repeats the setpoint is no ambiguity."""
    system = load_system("dc_motor")
    for case, ambiguous in (("setpoint between the sensor frame and the command", True), (None, False)):
        frames = TIMING_CASES[case](_nominal_frames()) if case else _nominal_frames()
        path = tmp_path / "timed.log"
        _write_candump(frames, path)
        log = read_log(path, system)
        setpoint, missing = log.samples["setpoint"].to_numpy(), log.missing["setpoint"].to_numpy()
        steps = np.flatnonzero(np.diff(setpoint)) + 1  # the first sample with the new value
        if not ambiguous:
            assert not missing.any() and len(steps) >= 3
            continue
        assert len(steps) >= 3 and np.array_equal(np.flatnonzero(missing), steps - 1), (steps, np.flatnonzero(missing))
        assert (setpoint[steps - 1] == setpoint[steps - 2]).all()  # held at the step


def test_the_frame_clock_follows_a_drift_the_fixed_grid_could_not():
    """1000 ppm for 20 s is 20 ms, 0.4 of a period: a grid fixed at the first frame loses the
    anchor frames after 7 s; the frame clock keeps them at the windows' expected instants."""
    from toolchain.frameclock import GUARD, windows
    anchor = np.array([t for k, _, t in TIMING_CASES["every ECU +1000 ppm"](_nominal_frames()) if k == SPEED])
    starts, ends, has = windows(anchor, PERIOD_US)
    assert has.all() and len(starts) == len(anchor)
    deviation = anchor - (starts + int(GUARD * PERIOD_US))
    assert np.abs(deviation).max() < 0.03 * PERIOD_US, np.abs(deviation).max()
    fixed = (anchor - anchor[0]) - PERIOD_US * np.round((anchor - anchor[0]) / PERIOD_US)
    assert np.abs(fixed).max() > 0.35 * PERIOD_US  # what the ideal grid would have had to absorb


@pytest.mark.parametrize("every", [2, 3])
def test_an_anchor_of_another_period_is_refused(every, tmp_path):
    """An anchor message sent every 2 or 3 periods is not a lossy log: refused, saying why."""
    from toolchain.errors import InputError
    frames = _nominal_frames()
    speed = [f for f in frames if f[0] == SPEED]
    kept = {f[2] for f in speed[::every]}
    path = tmp_path / "slow.log"
    _write_candump([f for f in frames if f[0] != SPEED or f[2] in kept], path)
    with pytest.raises(InputError, match="sample windows|missing samples a log may have"):
        read_log(path, load_system("dc_motor"))


def test_a_lost_measured_value_is_filled_between_neighbours_and_a_command_held(tmp_path):
    """The batch stages need a value at every sample: a lost speed or current frame is filled
    linearly between its neighbours, a lost command held (as the actuator holds it); both stay
    marked missing, where the IDS coasts."""
    system = load_system("dc_motor")
    frames = _nominal_frames()
    path = tmp_path / "full.log"
    _write_candump(frames, path)
    full = read_log(path, system)
    k = 200
    t_k = full.t0 + k * system.sample_time
    dropped = [f for f in frames if not (f[0] in (SPEED, PWM) and abs(f[2] / 1e6 - t_k) < 0.02)]
    assert len(dropped) == len(frames) - 2
    path = tmp_path / "lossy.log"
    _write_candump(dropped, path)
    lossy = read_log(path, system)
    assert lossy.missing.loc[k, "speed"] and lossy.missing.loc[k, "pwm"]
    speed = full.samples["speed"]
    assert lossy.samples.loc[k, "speed"] == 0.5 * (speed[k - 1] + speed[k + 1])
    assert lossy.samples.loc[k, "pwm"] == full.samples.loc[k - 1, "pwm"]


def test_a_sensor_on_its_own_clock_is_resampled_at_the_anchors_instant(tmp_path):
    """The current sensor's clock 200 ppm off the speed sensor's puts its frames half a period
    away after 2.5 min; resampled at each sample's instant, its value stays within a quarter of
    a period's change of the ideal clocks' (held, it would take the frame half a period away)."""
    system = load_system("dc_motor")
    frames = _nominal_frames(20.0)
    offset = 20_000  # us: the current sensor's frames 0.4 of a period late (a drift accumulated)
    moved = sorted(((k, d, t + offset) if k == CURRENT else (k, d, t) for k, d, t in frames), key=lambda f: f[2])
    paths = [tmp_path / "ideal.log", tmp_path / "late.log"]
    _write_candump(frames, paths[0])
    _write_candump(moved, paths[1])
    ideal, late = (read_log(p, system).samples["current"].to_numpy() for p in paths)
    n = min(len(ideal), len(late)) - 1
    # the late frame at t + 0.4 T carries the value sampled at t: interpolated at t + 0 it is
    # 0.6 of it and 0.4 of the one before (the ideal value of the sample before), to 2 LSB (the
    # ideal frame itself comes a frame time after the instant; the fraction is truncated)
    expected = np.round((0.6 * ideal[1:n] + 0.4 * ideal[:n - 1]) / 0.001) * 0.001
    assert np.abs(late[1:n] - expected).max() <= 0.0021
    held = ideal[1:n]  # what holding the late frame would give: a drift of 0.4 of each change
    assert np.abs(held - expected).max() > 0.1


@pytest.mark.parametrize("case", list(TIMING_CASES))
def test_a_log_read_in_blocks_gives_the_samples_of_one_read(case, tmp_path):
    """The reader holds a block of frames at a time (bounded memory): wherever the blocks end, in
    the middle of a window, of a lost frame's gap or of a resampled signal's span, the samples,
    the missing marks, the frame counts and the frame table are those of a read in one block."""
    from toolchain.logs import read_can_log
    system = load_system("dc_motor")
    path = tmp_path / "timed.log"
    _write_candump(TIMING_CASES[case](_nominal_frames()), path)
    whole = read_can_log(path, system, keep_frames=True, block_frames=10 ** 9)
    for block in (1, 7, 64, 1000):
        part = read_can_log(path, system, keep_frames=True, block_frames=block)
        assert part.samples.equals(whole.samples), f"{case}: samples differ in blocks of {block}"
        assert part.missing.equals(whole.missing) and part.frame_counts.equals(whole.frame_counts), block
        assert part.frames.drop(columns="data").equals(whole.frames.drop(columns="data")), block
        assert list(part.frames["data"]) == list(whole.frames["data"]), block


def test_frames_a_logger_wrote_out_of_order_are_read_as_in_one_block(tmp_path):
    """A logger's buffers may write frames up to a period out of order; blocks that end between
    a late frame and the ones it belongs before still give the samples of one read."""
    from toolchain.logs import read_can_log
    system = load_system("dc_motor")
    frames = TIMING_CASES["anchor jitter +-50 % between frames"](_nominal_frames())
    rng = random.Random(4)
    written = list(frames)
    for i in range(1, len(written) - 3, 7):  # swap neighbours less than a period apart
        j = i + rng.randint(1, 3)
        if abs(written[j][2] - written[i][2]) < 0.9 * PERIOD_US:
            written[i], written[j] = written[j], written[i]
    path = tmp_path / "unordered.log"
    path.write_text("".join(f"({t / 1e6:.6f}) can0 {k:03X}#{d.hex().upper()}\n" for k, d, t in written))
    whole = read_can_log(path, system, block_frames=10 ** 9)
    for block in (1, 5, 333):
        part = read_can_log(path, system, block_frames=block)
        assert part.samples.equals(whole.samples) and part.missing.equals(whole.missing), block
    ordered = tmp_path / "ordered.log"
    _write_candump(frames, ordered)
    assert whole.samples.equals(read_log(ordered, system).samples)  # the reader sorts what the logger swapped
