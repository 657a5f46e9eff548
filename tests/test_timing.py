"""Frame timing as evidence (toolchain.timing): frames too soon, frames missing and a sender off
its own clock raise alarms of their own, calibrated on nominal frames; the generated C raises
them bit for bit as the Python reference; and the network attacker's tactics (toolchain.redteam)
are seen on the testbed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import real_data
from toolchain.calibrate.timing import calibrate_timing, log_frame_times, monitored_messages
from toolchain.can_codec import frame_key
from toolchain.canlog import read_frames
from toolchain.errors import InputError
from toolchain.frameclock import to_us
from toolchain.redteam import ATTACK_AT, run_tactic, tactics
from toolchain.runtime import IdsRuntime
from toolchain.schema import check_calibration
from toolchain.sim import simulate
from toolchain.sim.scenarios import Attack, Scenario
from toolchain.sim.testbed import with_clocks
from toolchain.system import load_system
from toolchain.timing import (
    BUS_ERRORS_BIT,
    EXTRA,
    MISSING,
    PHASE,
    RATE,
    RATE_BITS,
    RATE_LAGS,
    RATE_PERIODS,
    MessageTiming,
    TimingMonitor,
    block_rate,
    flag_bit,
)

REPO = Path(__file__).resolve().parents[1]
GENERATED = REPO / "generated"
SYSTEMS = {"dc_motor": (GENERATED, "realistic"), "lane_keeping": (GENERATED / "lane_keeping", "ideal")}
PERIOD = 50_000
MSG = MessageTiming(0x110, ("speed",), PERIOD, 40_000, 175_000, 3_000)


def _run(monitor, times, key=0x110):
    return [monitor.on_frame(key, t) for t in times]


def test_a_frame_inserted_anywhere_between_two_genuine_ones_is_extra_and_not_accepted():
    times = [i * PERIOD for i in range(10)]
    for at in (1, PERIOD // 2, PERIOD - 1_000):  # right after, halfway, just before the next genuine frame
        mon = TimingMonitor([MSG])
        frames = sorted(times + [4 * PERIOD + at])
        flags = _run(mon, frames)
        assert flags.count(flag_bit(0, EXTRA)) == 1 and not any(f & ~flag_bit(0, EXTRA) for f in flags), (at, flags)


def test_with_its_phase_judged_an_insertion_alarms_even_where_min_gap_is_below_half_a_period():
    loose = MessageTiming(0x110, ("speed",), PERIOD, 10_000, 175_000, 3_000)
    for at in range(2_000, PERIOD, 4_000):
        flags = _run(TimingMonitor([loose]), sorted([i * PERIOD for i in range(10)] + [4 * PERIOD + at]))
        assert any(flags), at


def test_a_silence_is_missing_once_at_a_window_close_and_not_again_at_the_next_frame():
    mon = TimingMonitor([MSG])
    _run(mon, [0, PERIOD, 2 * PERIOD])
    assert mon.at(2 * PERIOD + 170_000) == 0
    assert mon.at(2 * PERIOD + 180_000) == flag_bit(0, MISSING)
    assert mon.at(2 * PERIOD + 400_000) == 0  # raised once per silence
    assert mon.on_frame(0x110, 6 * PERIOD) == 0  # the frame after it: on its sender's instant, nothing more
    silent = TimingMonitor([MSG])  # no window closed meanwhile (a bus flooded): the frame after it tells
    _run(silent, [0, PERIOD])
    assert silent.on_frame(0x110, 6 * PERIOD) == flag_bit(0, MISSING)


def test_a_sender_that_steps_its_phase_is_seen_and_lost_frames_are_not_a_phase_step():
    mon = TimingMonitor([MSG])
    flags = _run(mon, [i * PERIOD for i in range(20)] + [i * PERIOD + 10_000 for i in range(20, 25)])
    assert flags[20] == flag_bit(0, PHASE) and not any(flags[:20])
    lossy = TimingMonitor([MSG])
    assert not any(_run(lossy, [i * PERIOD + (i % 3) * 500 for i in range(40) if i % 7 != 3]))


def test_a_burst_of_error_frames_beyond_the_windows_allowance_alarms_once_per_window():
    mon = TimingMonitor([MSG], max_bus_errors=1)
    assert mon.on_error() == 0 and mon.on_error() == BUS_ERRORS_BIT and mon.on_error() == 0
    assert mon.at(PERIOD) == 0 and mon.on_error() == 0  # the next window counts afresh
    assert TimingMonitor([MSG]).on_error() == 0  # no allowance calibrated: not judged


def test_error_frames_are_calibrated_from_their_nominal_rate():
    from toolchain.calibrate.timing import SPAN, bus_error_allowance
    from toolchain.can_codec import CAN_ERR_FLAG
    quiet = [("log", {SPAN: np.array([0, 4_800 * PERIOD]), CAN_ERR_FLAG: np.zeros(0, np.int64)})]
    assert bus_error_allowance(quiet, PERIOD, 1e-6)["max_per_sample"] == 1  # 0 in 4800 windows: a rate below 6.3e-4
    noisy = [("log", {SPAN: np.array([0, 4_800 * PERIOD]), CAN_ERR_FLAG: np.arange(0, 4_800 * PERIOD, 20 * PERIOD)})]
    allowance = bus_error_allowance(noisy, PERIOD, 1e-6)
    assert allowance["max_per_sample"] >= 3 and allowance["evidence"]["error_frames"] == 240


def test_the_clock_going_back_starts_a_tracker_afresh_and_other_ids_are_not_judged():
    mon = TimingMonitor([MSG])
    _run(mon, [10 * PERIOD, 11 * PERIOD])
    assert mon.on_frame(0x110, 2 * PERIOD) == 0 and mon.on_frame(0x110, 3 * PERIOD) == 0
    assert mon.on_frame(0x111, 3 * PERIOD + 5) == 0


def test_the_thresholds_are_beyond_the_nominal_spread_and_fail_plainly_where_jitter_hides_an_insertion():
    rng = np.random.default_rng(1)
    n = 10_000  # 39 rate blocks: enough steps between them to judge the rate by
    steady = (np.arange(n) * PERIOD + rng.integers(0, 2_000, n)).astype(np.int64)  # a delay within 2 ms
    jittery = (np.arange(n) * PERIOD + rng.integers(0, 30_000, n)).astype(np.int64)
    cal = calibrate_timing([(1, ("a",)), (2, ("b",))], [("log", {1: steady, 2: np.sort(jittery)})], 1e-6)
    a, b = cal.messages
    ea, eb = cal.evidence
    assert PERIOD / 2 < a.min_gap_us < np.diff(steady).min() and a.max_dev_us > 0 and not ea["weak"]
    assert a.max_gap_us > 2 * PERIOD and ea["alarms"] == 0 and ea["missing_frames_alarmed"] >= 2
    assert b.max_dev_us == 0 and any("not judged" in w for w in eb["weak"]) and eb["alarms"] == 0


def test_a_sender_whose_frames_come_in_bursts_is_judged_by_its_gaps_alone_and_quiet_on_its_own_log():
    """J1939's 0x18FEDF00-like senders: a few frames 20 ms apart, then 100 ms (a real log's start)."""
    times = np.array([0, 20_000, 40_000] + [40_000 + 100_000 * i for i in range(1, 300)], np.int64)
    cal = calibrate_timing([(1, ("a",))], [("log", {1: times})], 1e-6)
    m, e = cal.messages[0], cal.evidence[0]
    assert m.max_dev_us == 0 and m.min_gap_us < 20_000 and e["alarms"] == 0, (m, e)


def _sender(rng, n, ppm, jitter_us, first=0, start_us=0.0):
    """Frames first..first+n-1 of a sender whose clock runs `ppm` fast, each up to jitter_us late."""
    k = np.arange(first, first + n)
    return (start_us + k * PERIOD * (1 + ppm * 1e-6) + rng.uniform(0, jitter_us, n)).astype(np.int64)


def test_a_second_clock_taking_over_at_the_genuine_phase_is_seen_in_its_rate_and_nothing_else():
    """A gateway relaying the sender's frames on its own crystal (0 ppm against the sender's 85):
    the phase loop follows it, the rate of the block after the take-over's does not."""
    rng = np.random.default_rng(3)
    cal = calibrate_timing([(0x110, ("speed",))], [(f"log {i}", {0x110: _sender(rng, 3_000, 85, 1_500)}) for i in range(4)],
                           1e-6)
    msg, evidence = cal.messages[0], cal.evidence[0]
    assert msg.max_rate_step and evidence["rate"]["steps"] >= 30 and not evidence["weak"], evidence
    assert 10 < evidence["rate"]["smallest_step_alarmed_ppm"] < 85, evidence["rate"]
    for take_over in (300, 400, 500):  # anywhere in a block
        genuine = _sender(rng, take_over, 85, 1_500)
        relayed = (genuine[-1] + np.arange(1, 1_200) * PERIOD).astype(np.int64)
        flags = _run(TimingMonitor([msg]), np.concatenate([genuine, relayed]).tolist())
        raised = [i for i, f in enumerate(flags) if f]
        assert raised and all(flags[i] == flag_bit(0, RATE) for i in raised), (take_over, raised)
        assert take_over < raised[0] <= take_over + RATE_LAGS * RATE_PERIODS + RATE_PERIODS // 4, (take_over, raised)
    # the sender itself, fresh, with a frame lost now and then: no alarm of any kind
    fresh = _sender(rng, 20_000, 85, 1_500)
    assert not any(_run(TimingMonitor([msg]), [t for i, t in enumerate(fresh.tolist()) if i % 97 != 5]))


def test_the_rate_is_not_judged_from_too_few_blocks_and_calibrate_says_why():
    """The benign real logs (30-90 s) hold too few blocks to bound a rate step: not judged, said."""
    rng = np.random.default_rng(4)
    cal = calibrate_timing([(0x110, ("speed",))], [("short", {0x110: _sender(rng, 2_000, 85, 1_500)})], 1e-6)
    assert cal.messages[0].max_rate_step == 0
    assert any("clock rate is not judged" in w and "30 are needed" in w for w in cal.evidence[0]["weak"])
    assert "rate step" not in cal.lines()[1] and "weak: its clock rate is not judged" in "\n".join(cal.lines())


def test_block_rate_is_the_slope_between_the_earliest_frames_truncated_as_c():
    assert block_rate((0, 0), (200, 100)) == (100 << RATE_BITS) // 200
    assert block_rate((10, 50), (210, -50)) == -((100 << RATE_BITS) // 200)  # toward zero, not floor
    assert block_rate((0, 0), (192, -7)) == -((7 << RATE_BITS) // 192)


def test_the_committed_calibrations_hold_the_timing_residuals_and_an_edited_one_is_refused():
    from toolchain.detectors.artifact import load_model
    for name, (root, _) in SYSTEMS.items():
        system = load_system(name)
        cal = json.loads((root / "calibration.json").read_text())
        keys = {m["key"] for m in cal["timing"]["messages"]}
        assert keys == {k for k, _ in monitored_messages(system)}
        model = load_model(root / "model.json", system)
        edited = json.loads(json.dumps(cal))
        edited["timing"]["messages"][0]["max_dev_us"] = edited["timing"]["messages"][0]["period_us"]
        with pytest.raises(InputError, match=r"timing\.messages\[0\]\.max_dev_us: must be 0 to"):
            check_calibration("calibration.json", edited, system, model)


def _ids(name):
    root, _ = SYSTEMS[name]
    system = load_system(name)
    return system, IdsRuntime(system, root / "calibration.json", root / "model.json", root / "localization.json")


def _alarms(name, frames):
    """(timing events, residual events) of the IDS on (key, data, t_us) frames, as `idtool detect` runs it."""
    system, ids = _ids(name)
    sampler = ids.sampler()
    events = []
    for key, data, t_us in frames:
        for sample in sampler.on_frame(key, data, t_us / 1e6):
            events += ids.feed_sample(sample)
    for sample in sampler.flush():
        events += ids.feed_sample(sample)
    return [e for e in events if e.kind == "timing"], [e for e in events if e.kind != "timing"]


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_nominal_runs_under_the_systems_clocks_raise_no_timing_alarm(name):
    """Seeds the calibration did not see (calibrate.timing simulates from seed 3000 on)."""
    system = load_system(name)
    clocked = with_clocks(system, SYSTEMS[name][1])
    for seed in (11, 12, 13):
        run = simulate(clocked, Scenario("nominal", ""), 30.0, seed)
        timing, _ = _alarms(name, [(f.can_id, f.data, f.t_us) for f in run.frames])
        assert not timing, f"{name} seed {seed}: {[(e.t, e.residuals) for e in timing[:3]]}"


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_each_tactic_is_seen_on_the_testbed(name):
    """The red team's tactics (bench/red_team.py measures them over noisy runs): the network
    tricks never delay the attack's detection by more than one sample over the plain attack;
    fabricated frames are seen at their first; three or more suppressed anchor frames are seen
    as missing within four samples of the first (fewer are what the bus loses anyway: the
    attack after them is detected as without them)."""
    system = load_system(name)
    root, clocks = SYSTEMS[name]
    period = system.sample_time
    outcomes = {t.name: (t, run_tactic(system, t, 21, root, clocks)) for t in tactics(system)}
    plain = outcomes["plain sensor attack"][1].first_alarm
    assert plain is not None and plain - ATTACK_AT < 3 * period
    for tactic, o in outcomes.values():
        # a relay on ideal clocks is the genuine sender again, frame for frame: nothing can tell it
        unseen = tactic.name == "slow ramp inside the sensor" or tactic.clock_only and clocks == "ideal"
        assert o.first_alarm is not None or unseen, tactic.name
        if tactic.plain == "plain sensor attack":
            assert o.first_alarm - tactic.attack_at <= plain - ATTACK_AT + period + 1e-6, (tactic.name, o)
        if tactic.name.endswith("suppressed, then the attack"):
            k = int(tactic.name.split()[0])
            if k >= 3:
                assert o.kind == "timing" and o.first_timing_alarm - tactic.trick_at < 4 * period, (tactic.name, o)
        if tactic.name.startswith("frames fabricated") or tactic.name.startswith("sensor bus-off"):
            assert o.kind == "timing" and o.first_alarm - tactic.trick_at < period, (tactic.name, o)
        if tactic.clock_only and clocks == "realistic":  # ideal clocks: nothing to tell
            assert o.first_timing_alarm is not None and o.first_timing_alarm - tactic.trick_at <= tactic.within * period, o


def _c_timing(exe, frames, loops):
    from toolchain.codegen import harness as ids_c
    return ids_c.run_host(exe, ids_c.frame_records(frames), loops)


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    from toolchain.cli import main
    from toolchain.codegen import harness as ids_c
    out = {}
    for name, (root, _) in SYSTEMS.items():
        for numeric in ("float", "fixed"):
            src = tmp_path_factory.mktemp(f"timing-{name}-{numeric}")
            assert main(["codegen", "--system", name, "--target", "host", "--numeric", numeric,
                         "--calibration", str(root / "calibration.json"), "--model", str(root / "model.json"),
                         "--localization", str(root / "localization.json"), "-o", str(src)]) == 0
            out[name, numeric] = ids_c.build_host(src, src)
    return out


def _tactic_frames(name):
    """Frames of a run with every trick at once: suppressed anchor frames, then fabricated ones at
    twice the rate, then a bus-off and replay, on the system's clocks."""
    system = load_system(name)
    anchor, output = system.roles.sample_anchor, system.roles.plant_outputs[0]
    T = system.sample_time
    attacks = (Attack("suppress", anchor, 4.0 - 0.5 * T, 4.0 + 4.5 * T),
               Attack("masquerade", output, 6.0, 7.0, 0.0, rate=2.0, kind="offset"),
               Attack("bus_off", anchor, 9.0, 12.0), Attack("replay", anchor, 9.0, 12.0, 1.0))
    run = simulate(with_clocks(system, SYSTEMS[name][1]), Scenario("tricks", "", attacks), 12.0, 5)
    return [(f.can_id, f.data, f.t_us) for f in run.frames]


@pytest.mark.parametrize("numeric", ["float", "fixed"])
@pytest.mark.parametrize("name", list(SYSTEMS))
def test_the_c_raises_the_timing_alarms_python_does(name, numeric, hosts):
    """Per frame, the timing flags that went with the last sample stepped: host C == FrameSampler."""
    system, ids = _ids(name)
    frames = _tactic_frames(name)
    c = _c_timing(hosts[name, numeric], frames, len(ids.cfg.loops))
    sampler = ids.sampler()
    steps, last, want = 0, 0, []
    for key, data, t_us in frames:
        for sample in sampler.on_frame(key, data, t_us / 1e6):
            steps, last = steps + 1, sample.timing
        want.append((steps, last))
    assert np.array_equal(c.steps, [s for s, _ in want])
    assert np.array_equal(c.timing, [t for _, t in want]), f"{name} {numeric}: the timing flags differ"
    words = {t for _, t in want if t}
    extra = sum(flag_bit(j, EXTRA) for j in range(len(ids.cfg.timing)))
    missing = sum(flag_bit(j, MISSING) for j in range(len(ids.cfg.timing)))
    assert any(w & extra for w in words) and any(w & missing for w in words), words
    assert any(w & BUS_ERRORS_BIT for w in words), words  # the bus-off's error frames


def _relayed_frames(seed):
    """Frames of the DC motor's relay tactic (its realistic clocks): the sensor's id taken over at its
    phase by a gateway on its own clock, long enough for the rate to see it."""
    system = load_system("dc_motor")
    tactic = next(t for t in tactics(system) if t.name.startswith("sensor relayed"))
    run = simulate(with_clocks(system, "realistic"), tactic.scenario, tactic.duration, seed)
    return tactic, [(f.can_id, f.data, f.t_us) for f in run.frames]


@pytest.mark.parametrize("numeric", ["float", "fixed"])
def test_the_c_raises_the_rate_alarm_python_does(numeric, hosts):
    """A take-over only the sender's clock rate shows: host C == FrameSampler, per frame, and the
    rate alarm is among the flags."""
    system, ids = _ids("dc_motor")
    _, frames = _relayed_frames(7)
    c = _c_timing(hosts["dc_motor", numeric], frames, len(ids.cfg.loops))
    sampler = ids.sampler()
    last, want = 0, []
    for key, data, t_us in frames:
        for sample in sampler.on_frame(key, data, t_us / 1e6):
            last = sample.timing
        want.append(last)
    assert np.array_equal(c.timing, want), f"{numeric}: the timing flags differ"
    anchor = [j for j, m in enumerate(ids.cfg.timing) if system.roles.sample_anchor in m.signals][0]
    assert any(w & flag_bit(anchor, RATE) for w in want)


def _command_masquerade_frames(name, seed):
    """Frames of a run whose command is fabricated at twice its rate, +30 %: an external attack on
    the controller's output, whose pattern the controller's own compromise would also give."""
    system = load_system(name)
    attacks = (Attack("masquerade", system.roles.plant_inputs[0], 6.0, 8.0, 0.3, rate=2.0),)
    run = simulate(with_clocks(system, SYSTEMS[name][1]), Scenario("command masquerade", "", attacks), 10.0, seed)
    return [(f.can_id, f.data, f.t_us) for f in run.frames]


@pytest.mark.parametrize("numeric", ["float", "fixed"])
@pytest.mark.parametrize("name", list(SYSTEMS))
def test_the_c_narrows_an_ambiguous_row_by_frame_timing_as_python_does(name, numeric, hosts):
    """A row that an internal and an external attack share is narrowed to the external pair when
    the target's own frames raised a timing alarm (timing.narrowed_pair): the C's out.pair at the
    step that reports the row is Python's event.pair + 1, 0 where it stands as it is."""
    system, ids = _ids(name)
    narrowed = 0
    for seed in (0, 1):
        frames = _command_masquerade_frames(name, seed)
        c = _c_timing(hosts[name, numeric], frames, len(ids.cfg.loops))
        system, ids = _ids(name)
        sampler = ids.sampler()
        want = {}  # the step (count of samples) that completed each residual event: its pair
        for key, data, t_us in frames:
            for sample in sampler.on_frame(key, data, t_us / 1e6):
                for event in ids.feed_sample(sample):
                    if event.kind == "residual" and event.row is not None:
                        want[ids.samples] = 0 if event.pair is None else event.pair + 1
        assert want, f"{name} seed {seed}: no alarm"
        for steps, pair in want.items():
            first = int(np.flatnonzero(c.steps == steps)[0])
            assert c.pair[first] == pair, (name, numeric, seed, steps, c.pair[first], pair)
        narrowed += sum(1 for p in want.values() if p)
    if name == "lane_keeping":  # its command attack's row is shared by controller/internal and external
        assert narrowed, "frame timing narrowed no row"


def test_the_avr_raises_the_timing_alarms_python_does(tmp_path):
    from toolchain.cli import main
    from toolchain.codegen import harness as ids_c
    missing = ids_c.avr_tools_missing()
    if missing:
        pytest.skip(missing)
    assert main(["codegen", "--target", "avr", "-o", str(tmp_path / "src")]) == 0
    build = ids_c.build_avr(tmp_path / "src", tmp_path)
    system, ids = _ids("dc_motor")
    frames = [f for f in _tactic_frames("dc_motor") if 3_500_000 <= f[2] < 7_500_000]
    c = ids_c.run_avr(build, ids_c.frame_records(frames), len(ids.cfg.loops))
    sampler = ids.sampler()
    last, want = 0, []
    for key, data, t_us in frames:
        for sample in sampler.on_frame(key, data, t_us / 1e6):
            last = sample.timing
        want.append(last)
    assert np.array_equal(c.timing, want) and any(want)


def test_the_avr_narrows_a_row_by_frame_timing_as_python_does(tmp_path):
    """Lane keeping's command fabricated at twice its rate, under simavr: out.pair as Python's."""
    from toolchain.cli import main
    from toolchain.codegen import harness as ids_c
    missing = ids_c.avr_tools_missing()
    if missing:
        pytest.skip(missing)
    root = SYSTEMS["lane_keeping"][0]
    assert main(["codegen", "--system", "lane_keeping", "--target", "avr", "--calibration", str(root / "calibration.json"),
                 "--model", str(root / "model.json"), "--localization", str(root / "localization.json"),
                 "-o", str(tmp_path / "src")]) == 0
    build = ids_c.build_avr(tmp_path / "src", tmp_path)
    system, ids = _ids("lane_keeping")
    frames = [f for f in _command_masquerade_frames("lane_keeping", 0) if f[2] < 7_500_000]
    c = ids_c.run_avr(build, ids_c.frame_records(frames), len(ids.cfg.loops))
    sampler, want = ids.sampler(), {}
    for key, data, t_us in frames:
        for sample in sampler.on_frame(key, data, t_us / 1e6):
            for event in ids.feed_sample(sample):
                if event.kind == "residual" and event.row is not None:
                    want[ids.samples] = 0 if event.pair is None else event.pair + 1
    assert any(want.values()), want
    for steps, pair in want.items():
        assert c.pair[int(np.flatnonzero(c.steps == steps)[0])] == pair, (steps, pair)


REAL_BENIGN = {"motec": ("motec", "can_sample.log"), "crysys": ("crysys", "S-1-1-benign.log"),
               "j1939": ("j1939", "normal.log")}


@pytest.mark.parametrize("log", list(REAL_BENIGN))
def test_benign_real_logs_calibrated_on_one_half_raise_no_timing_alarm_on_the_other(log):
    """Real ECUs' own clocks, jitter and loggers (nobody here made them): the ten busiest ids of
    each benign log, calibrated at P = 1e-6 on one half, judged on the other, both ways round."""
    frames = read_frames(real_data("can", *REAL_BENIGN[log]))
    keys = np.array([frame_key(int(i), bool(e)) for i, e in zip(frames["can_id"], frames["extended"])])
    t = to_us(frames["t"].to_numpy())
    ids, counts = np.unique(keys, return_counts=True)
    busiest = [int(k) for k in ids[np.argsort(-counts, kind="stable")][:10]]
    middle = (int(t.min()) + int(t.max())) // 2
    halves = [t < middle, t >= middle]
    for train, judge in ((halves[0], halves[1]), (halves[1], halves[0])):
        cal = calibrate_timing([(k, (f"{k:x}",)) for k in busiest],
                               [("half", {k: np.sort(t[train & (keys == k)]) for k in busiest})], 1e-6)
        mon = TimingMonitor(cal.messages)
        sel = judge & np.isin(keys, busiest)
        order = np.argsort(t[sel], kind="stable")
        raised = [(int(x), mon.at(int(x)) | mon.on_frame(int(k), int(x))) for k, x in zip(keys[sel][order], t[sel][order])]
        assert not [r for r in raised if r[1]], f"{log}: alarms at {[r for r in raised if r[1]][:3]}"


def test_the_committed_real_excerpt_has_its_timing_calibrated(tmp_path):
    """Always runs (tests/fixtures/real): the motec car's 1.5 s excerpt through log_frame_times."""
    from tests.test_real_logs import MOTEC_SYSTEM
    fixture = REPO / "tests" / "fixtures" / "real"
    (tmp_path / "system.toml").write_text(MOTEC_SYSTEM.format(dbc=fixture / "sample_can_spec.dbc"))
    system = load_system(tmp_path / "system.toml")
    times = log_frame_times(fixture / "motec_1s5.log", system)
    cal = calibrate_timing(monitored_messages(system), [("excerpt", times)], 1e-6)
    assert [round(m.period_us / 1000) for m in cal.messages] == [20, 10]  # SPEED 0xD1 at 20 ms, THROTTLE 0x140 at 10 ms
    assert all(e["alarms"] == 0 and e["frames"] > 60 for e in cal.evidence)


def test_the_readers_keep_error_frames_for_the_timing_residuals_and_skip_them_otherwise(tmp_path):
    """candump -L (line by line where a chunk holds one), candump text and python-can's .asc:
    an error frame is CAN_ERR_FLAG | its class with keep_errors, and skipped and counted without."""
    from toolchain.can_codec import CAN_ERR_FLAG
    from toolchain.canlog import FrameStream, write_frames
    frames = [(i * PERIOD, 0x110, bytes(2)) for i in range(5)] + [(2 * PERIOD + 100, CAN_ERR_FLAG | 0x80, bytes(8))]
    frames.sort()
    for suffix in (".log", ".asc"):
        path = tmp_path / f"errors{suffix}"
        write_frames(frames, path, suffix)
        kept = [int(k) for b in FrameStream(path, keep_errors=True) for k in b.key]
        assert sum(bool(k & CAN_ERR_FLAG) for k in kept) == 1 and len(kept) == 6, (suffix, kept)  # ASC: no class
        stream = FrameStream(path)
        assert sum(len(b) for b in stream) == 5 and stream.skipped == {"error frames": 1}, suffix
