"""The timing residuals' thresholds (toolchain.timing), per monitored message, from nominal frames.

Jitter is bounded, not Gaussian: a sender's frames come late by its task's and the bus's
queueing, never by an unbounded tail. So each threshold lies MARGIN beyond the widest the nominal
frames went (and floor_us more: two frames' time on the bus), and the evidence for the false-alarm
target is the count of nominal frames judged without an alarm, as a Clopper-Pearson bound. Lost
frames are the exception: a bus loses frames at random, so the ``missing`` threshold is the
shortest run of lost frames whose probability, at the 95 % bound on the loss rate the logs show,
is within the target (and longer than any run they hold).

Where the logs hold no frames (CSV logs), a system with a testbed is calibrated on nominal runs
of it under each of its clock profiles (the realistic jitter and loss); otherwise there are no
timing residuals, and calibrate says so.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from ..can_codec import CAN_ERR_FLAG, SignalCodec
from ..canlog import FrameStream, is_can_log
from ..frameclock import to_us
from ..sim import scenario, simulate
from ..sim.testbed import with_clocks
from ..timing import MAX_MESSAGES, RATE_LAGS, RATE_PERIODS, MessageTiming, TimingCalibration, TimingMonitor, rate_ppm
from .thresholds import clopper_pearson_upper

__all__ = ["FRAME_BITS", "MARGIN", "MIN_RATE_STEPS", "SIMULATED_DURATION", "SIMULATED_RUNS", "SPAN", "WEAK_RATE_PPM",
           "bus_error_allowance", "calibrate_timing", "floor_us", "frame_logs", "log_frame_times",
           "monitored_messages", "rate_threshold", "replay_frames", "simulated_frame_times"]

MARGIN = 1.0  # thresholds lie as far again beyond the nominal spread
# and two frames' time on the bus more: a frame waits for one being sent and may lose arbitration
# to another, whichever frames happen to be queued (a lost frame of another id moves the rest)
FRAME_BITS = 160  # a classic 8-byte frame with its worst-case stuff bits and interframe space
SIMULATED_RUNS = 4  # nominal testbed runs per clock profile, where the logs hold no frames
SIMULATED_DURATION = 120.0  # s each: two or more whole rate blocks (timing.RATE_PERIODS) at the DC motor's 50 ms
SPAN = -1  # log_frame_times' key of a log's first and last frame time
# Crystals of ECUs differ by tens to a few hundred ppm: a rate threshold beyond this leaves most
# masqueraders unseen in the rate, and calibrate says so
WEAK_RATE_PPM = 200.0
MIN_RATE_STEPS = 30  # steps between consecutive whole rate blocks in the nominal logs, to judge a rate by


def monitored_messages(system) -> list[tuple[int, tuple[str, ...]]]:
    """(key, signals) of every message that carries a system signal, in the signals' order."""
    codec = SignalCodec(system)
    out: dict[int, list[str]] = {}
    for name in system.signals:
        out.setdefault(codec.signal_key(name), []).append(name)
    return [(key, tuple(names)) for key, names in out.items()]


def log_frame_times(path: str | Path, system, channel: str | None = None) -> dict[int, np.ndarray]:
    """{key: the times (integer us, sorted) of the frames of each monitored message} in a CAN
    log, the frames the IDS decodes (the DBC's length at least); under CAN_ERR_FLAG the error
    frames', and under SPAN the log's first and last frame."""
    codec = SignalCodec(system)
    lengths = {key: codec.messages[key].length for key, _ in monitored_messages(system)}
    parts: dict[int, list[np.ndarray]] = {key: [] for key in [*lengths, CAN_ERR_FLAG]}
    first = last = None
    for block in FrameStream(path, channel, keep_errors=True):
        t = to_us(block.t)
        if len(t):
            first = int(t.min()) if first is None else min(first, int(t.min()))
            last = int(t.max()) if last is None else max(last, int(t.max()))
        for key, length in lengths.items():
            rows = (block.key == key) & (block.length >= length)
            if rows.any():
                parts[key].append(t[rows])
        errors = (block.key & CAN_ERR_FLAG) != 0
        if errors.any():
            parts[CAN_ERR_FLAG].append(t[errors])
    out = {key: np.sort(np.concatenate(p)) if p else np.zeros(0, np.int64) for key, p in parts.items()}
    out[SPAN] = np.array([first, last] if first is not None else [], np.int64)
    return out


def simulated_frame_times(system, seed: int) -> list[tuple[str, dict[int, np.ndarray]]]:
    """Nominal testbed runs under every clock profile the system has (the ideal clocks where it
    has none): (what each run is, its frame times as log_frame_times gives them)."""
    profiles = list(system.simulator.get("clock_profiles", {})) or ["ideal"]
    keys = [key for key, _ in monitored_messages(system)]
    out = []
    for profile in profiles:
        clocked = with_clocks(system, profile)
        for run in range(SIMULATED_RUNS):
            s = seed + 3000 + run
            result = simulate(clocked, scenario("nominal", SIMULATED_DURATION, system=clocked), SIMULATED_DURATION, s)
            times = {key: np.array(sorted(f.t_us for f in result.frames if f.can_id == key), np.int64)
                     for key in [*keys, CAN_ERR_FLAG]}
            times[SPAN] = np.array([result.frames[0].t_us, result.frames[-1].t_us], np.int64)
            out.append((f"testbed nominal, {profile} clocks, {SIMULATED_DURATION:g} s, seed {s}", times))
    return out


def _period(times: list[np.ndarray]) -> int | None:
    gaps = np.concatenate([np.diff(t) for t in times if len(t) > 1]) if times else np.zeros(0)
    if not len(gaps):
        return None
    rough = float(np.median(gaps))
    if rough <= 0:
        return None
    per_log = []
    for t in times:
        if len(t) > 1:
            span = float(t[-1] - t[0])
            periods = max(1, int(round(span / rough)))
            per_log.append(span / periods)
    return max(1, int(round(float(np.median(per_log)))))


def floor_us(bitrate: float) -> int:
    """What every threshold adds to the nominal spread: two frames' time on a bus of `bitrate`."""
    return 2 * int(math.ceil(FRAME_BITS / bitrate * 1e6))


def bus_error_allowance(logs: list[tuple[str, dict[int, np.ndarray]]], sample_us: int, pfa: float) -> dict | None:
    """The error frames a sample's window may hold: the fewest whose count in one window, Poisson
    at the 95 % bound on the nominal rate per window, is as unlikely as `pfa`, and no fewer than
    the most one nominal window held (None where the logs say nothing of their span)."""
    windows, errors, most = 0, 0, 0
    for _, log in logs:
        span = log.get(SPAN, np.zeros(0))
        if len(span) != 2:
            continue
        windows += max(1, int((span[1] - span[0]) // sample_us) + 1)
        t = log.get(CAN_ERR_FLAG, np.zeros(0, np.int64))
        errors += len(t)
        if len(t):
            most = max(most, int(np.bincount((t - span[0]) // sample_us).max()))
    if not windows:
        return None
    rate_upper = float(stats.chi2.ppf(0.95, 2 * (errors + 1)) / 2 / windows)
    allowed = most
    while stats.poisson.sf(allowed, rate_upper) > pfa and allowed < 254:  # P(more than `allowed` in a window)
        allowed += 1
    return {"max_per_sample": allowed,
            "evidence": {"error_frames": errors, "windows": windows, "most_in_a_window": most,
                         "rate_per_window_upper_95": rate_upper,
                         "alarm_probability_bound": float(stats.poisson.sf(allowed, rate_upper))}}


def replay_frames(msg: MessageTiming, times: list[np.ndarray]) -> list[tuple[int, tuple[int, ...] | None]]:
    """Each log's frames of `msg` through a tracker of its thresholds, once: per frame its flags and,
    where it closed a rate block, that block's steps from the blocks before it. The tracker's state
    does not depend on max_rate_step (only its RATE flag does), so one pass serves the rate's
    threshold and the alarm count."""
    out = []
    for t in times:
        mon = TimingMonitor([msg])
        tracker, seen = mon.trackers[0], 0
        for x in t.tolist():
            flags = mon.on_frame(msg.key, x)
            closed = None
            if tracker.blocks != seen:
                seen, closed = tracker.blocks, tracker.rate_steps
            out.append((flags, closed))
    return out


def rate_threshold(msg: MessageTiming, closed: list[tuple[int, ...]], pfa: float) -> tuple[int, dict]:
    """A message's max_rate_step (0: not judged) and its evidence, from the rate blocks its nominal
    frames closed (each block's steps from the blocks before it: replay_frames).

    A block's rate rests on its earliest frames (timing.block_rate): its error is the difference
    of how late the least delayed frame of two quarter blocks came, whose tail is exponential (the
    minimum of many bounded delays), not Gaussian. So the steps between blocks beyond their median
    (at every lag judged) are taken as exponential, at the 95 % upper bound of their scale, out to
    the probability pfa * RATE_PERIODS / RATE_LAGS per block and lag (a block closes once in
    RATE_PERIODS samples), and never below
    (1 + MARGIN) times the largest step the nominal blocks show. With
    fewer than MIN_RATE_STEPS steps between whole blocks the largest says too little of the tail
    (the benign real logs, 30-90 s, hold 1-16, and a threshold twice their largest raised alarms
    on their other halves): the rate is not judged, and the evidence says why."""
    closed = closed if msg.max_dev_us else []  # an aperiodic sender has no rate to judge
    steps, blocks = [step for block in closed for step in block], len(closed)
    evidence = {"blocks": blocks, "block_periods": RATE_PERIODS, "steps": len(steps), "weak": []}
    if len(steps) < MIN_RATE_STEPS:
        why = ("its sender is aperiodic" if not msg.max_dev_us
               else f"the logs hold {len(steps)} steps between whole blocks of {RATE_PERIODS} periods "
                    f"({RATE_PERIODS * msg.period_us / 1e6:.1f} s each) where {MIN_RATE_STEPS} are needed")
        evidence["weak"].append(f"its clock rate is not judged: {why} (a masquerader's clock is not seen in its rate)")
        return 0, evidence
    x = np.sort(np.asarray(steps, float))
    u = float(np.median(x))
    excess = x[x > u] - u
    # the exponential tail beyond the median, its scale at its 95 % upper bound (2 n b / scale ~ chi2(2 n))
    scale = 2 * len(excess) * float(excess.mean()) / float(stats.chi2.ppf(0.05, 2 * len(excess))) if len(excess) else 0.0
    per_block = min(0.5, pfa * RATE_PERIODS / RATE_LAGS)  # a block's alarm is one of RATE_PERIODS samples, on any lag
    tail = u + scale * math.log(len(excess) / len(x) / per_block) if len(excess) else u
    threshold = max(1, int(math.ceil(max(tail, (1 + MARGIN) * float(x[-1])))))
    ppm = rate_ppm(threshold, msg.period_us)
    evidence |= {"largest_step_ppm": rate_ppm(float(x[-1]), msg.period_us), "median_step_ppm": rate_ppm(u, msg.period_us),
                 "tail_scale_upper_95_ppm": rate_ppm(scale, msg.period_us), "smallest_step_alarmed_ppm": ppm,
                 "tail_probability_per_block": per_block}
    if ppm > WEAK_RATE_PPM:
        evidence["weak"].append(f"a step in its clock rate alarms beyond {ppm:.0f} ppm only: a masquerader whose crystal "
                                f"is within that of its sender's is not seen in its rate")
    return threshold, evidence


def calibrate_timing(messages: list[tuple[int, tuple[str, ...]]], logs: list[tuple[str, dict[int, np.ndarray]]],
                     pfa: float, bitrate: float = 500_000.0, sample_us: int | None = None) -> TimingCalibration | None:
    """Thresholds for each (key, signals) of `messages` (monitored_messages; MAX_MESSAGES at most)
    from nominal frame times (log_frame_times per log) on a bus of `bitrate` bit/s, and with
    `sample_us` (the sample period) the error frames a window may hold; None when no message has
    two frames in any log."""
    messages = messages[:MAX_MESSAGES]
    floor = floor_us(bitrate)
    out, evidence = [], []
    for key, signals in messages:
        times = [log[key] for _, log in logs if len(log.get(key, ())) > 1]
        period = _period(times)
        if period is None:
            continue
        gaps = np.concatenate([np.diff(t) for t in times])
        expected = int(sum(round(float(t[-1] - t[0]) / period) + 1 for t in times))
        lost_per_gap = np.maximum(np.round(gaps / period).astype(np.int64) - 1, 0)
        lost, longest = int(lost_per_gap.sum()), int(lost_per_gap.max(initial=0))
        on_time = gaps[np.abs(gaps - period) < period / 2]
        shortest = int(on_time.min()) if len(on_time) else int(gaps.min())
        # the phase: the sender's tracked instant over the nominal frames, unjudged
        free = MessageTiming(key, signals, period, 0, 1 << 31, 0)
        devs = []
        for t in times:
            mon = TimingMonitor([free])
            for i, x in enumerate(t.tolist()):
                mon.on_frame(key, x)
                if i:
                    devs.append(mon.trackers[0].dev_us)
        jitter = int(np.abs(devs).max()) if devs else 0
        weak = []
        max_dev = int(math.ceil((1 + MARGIN) * jitter)) + floor
        if max_dev >= period // 2:
            weak.append(f"its jitter ({jitter} us) is a large share of its period: its phase is not judged "
                        "(a masquerader's clock is not seen in its timing)")
            max_dev = 0
        # two frames each within max_dev of instants a period apart: no frame the phase accepts is
        # extra; an aperiodic sender's frames may come as close as its closest nominal pair
        min_gap = (period - 2 * max_dev if max_dev
                   else max(0, int(math.floor(int(gaps.min()) / (1 + MARGIN))) - floor))
        if not max_dev and min_gap <= period // 2:  # with its phase judged, a frame inserted anywhere alarms
            weak.append(f"its shortest nominal gap ({int(gaps.min())} us of {period}) leaves min_gap {min_gap} us at most "
                        "half a period: a frame inserted halfway between two genuine ones is not seen")
        # missing: the shortest run of lost frames as unlikely as the target at the 95 % bound of the loss rate
        loss_upper = clopper_pearson_upper(lost, max(expected, lost + 1))
        run = longest + 1
        while loss_upper ** run > pfa and run < 1000:
            run += 1
        max_gap = (run * period + max(period // 2, 2 * max_dev) if max_dev
                   else int(math.ceil((1 + MARGIN) * int(gaps.max()))) + floor)  # aperiodic: no loss model holds
        msg = MessageTiming(key, signals, period, min_gap, max_gap, max_dev)
        replayed = replay_frames(msg, times)  # its rate not judged yet: the RATE flags are counted below
        max_step, rate_evidence = rate_threshold(msg, [c for _, c in replayed if c is not None], pfa)
        weak += rate_evidence.pop("weak")
        msg = replace(msg, max_rate_step=max_step)
        alarms = sum(bool(flags) or bool(max_step and closed and max(closed) > max_step) for flags, closed in replayed)
        judged = int(sum(len(t) - 1 for t in times))
        out.append(msg)
        evidence.append({"frames": judged, "alarms": alarms, "pfa_upper_95": clopper_pearson_upper(alarms, max(judged, 1)),
                         "shortest_gap_us": shortest, "largest_deviation_us": jitter, "lost_frames": lost,
                         "expected_frames": expected, "longest_loss_run": longest, "loss_rate_upper_95": loss_upper,
                         "missing_frames_alarmed": run, "missing_probability_bound": loss_upper ** run,
                         "rate": rate_evidence, "weak": weak})
    if not out:
        return None
    errors = bus_error_allowance(logs, sample_us, pfa) if sample_us else None
    return TimingCalibration(out, evidence, [name for name, _ in logs], pfa, errors)


def frame_logs(paths: list, system, channel: str | None, seed: int) -> list[tuple[str, dict[int, np.ndarray]]]:
    """The frame times to calibrate on: the CAN logs among `paths`, or, where there are none and
    the system has a testbed, simulated nominal runs (simulated_frame_times)."""
    logs = [(Path(p).name, log_frame_times(p, system, channel)) for p in paths if is_can_log(p)]
    if logs or not system.simulator or system.dbc_path is None:
        return logs
    return simulated_frame_times(system, seed)
