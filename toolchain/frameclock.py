"""The frame clock: how frames become samples, in one definition.

The IDS samples on the anchor ECU's own clock, not on an ideal grid fixed at the first frame: a
real ECU's clock drifts (up to +-1000 ppm against the logger and the other ECUs) and its frames
jitter (queueing, arbitration). Sample k's window opens GUARD periods before its expected anchor
frame and lasts a period plus a phase correction: the anchor frame of the window before, nearest
its expected instant, deviated by `dev` microseconds, and the window after next starts
`correction(dev)` = dev / 2^PLL_SHIFT (truncated toward zero) later. That is a first-order
phase-locked loop, delayed one sample so that every window is known when it opens and windows
never overlap or leave gaps: it follows a drift of d (a fraction of the period) with a lag of
2^PLL_SHIFT d periods (0.016 periods at 1000 ppm) and averages the jitter over about 2^PLL_SHIFT
frames.

A window without an anchor frame is a missing sample (the IDS coasts through it); more than
GAP_SAMPLES of them in a row restart the IDS at the next anchor frame. FrameSampler
(toolchain.sampler) and the generated ids_on_frame run this frame by frame in uint32
microseconds; `windows` runs it over a whole log for the batch reader and the testbed, with the
same integers, so all three form the same samples.

A sensor on another ECU than the anchor's samples the plant on its own clock: two clocks 200 ppm
apart put their instants half a period apart after two minutes, and the models relate values of
one instant. Such a signal (`interpolated`) is resampled at the sample's instant (its window's
expected anchor instant, start + GUARD) from its frames just before and after it, linearly in its
raw DBC field, in integers (`interpolate_raw`); a span over MAX_SPAN periods between them (a
frame lost) leaves it missing; before its first frame at or before an instant, its first frame
after it stands in (the first samples, which would otherwise be lost). Its value is known only once
its next frame came, so the IDS
steps a sample at the close of the window after it: one period of delay, on such systems only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FRACTION_BITS", "GAP_SAMPLES", "GUARD", "MAX_SPAN", "PLL_SHIFT", "WindowClock", "assign",
           "changed_after_anchor", "correction",
           "first_in_window", "fraction_bits", "guard_us", "interpolate_raw", "interpolate_raws", "interpolated",
           "max_span_us", "sampled_before", "samples_of", "taken_frames", "to_us", "unsure_after_anchor", "windows"]

# Fraction of a period a sample's window opens before its expected anchor frame. Other ECUs'
# frames may come that early (a setpoint sent ahead of its period) and the anchor's own jitter
# up to it: +-25 % per frame, +-50 % between frames, with the loop's lag and noise to spare.
GUARD = 0.35
# Samples in a row without an anchor frame that the IDS coasts through (filters predicting across
# the gap, nothing learned): an attacker who suppresses frames buys no fresh start. A longer gap,
# or a clock that jumps, restarts it at the next anchor frame, its filters starting time-varying
# from an unknown state (kalman.time_varying_start: judged from the first sample, never muted). A log
# reader takes a longer gap for two recordings.
GAP_SAMPLES = 10
PLL_SHIFT = 4  # the phase correction is 1/16 of the anchor frame's deviation
# An interpolated value is taken at a fraction of the span between its frames in 1/2^FRACTION_BITS
# (fewer for a period so long that the span's fraction would not fit the ECU's 32 bits).
FRACTION_BITS = 14
# Periods between the frames around a sample's instant beyond which one was lost (+-25 % jitter
# per frame leaves a span of 1.5 periods at most): its value there is missing.
MAX_SPAN = 1.5


def interpolated(system) -> list[str]:
    """The signals resampled at each sample's instant: what sensors on another ECU than the
    anchor's measure (plant outputs and context), each on that ECU's clock. Commands and
    setpoints are held values, and signals of the anchor's ECU share its instant."""
    roles = system.roles
    measured = set(roles.plant_outputs) | set(roles.context)
    senders = {name: ecu.name for ecu in system.ecus.values() for name in ecu.sends}
    anchor_ecu = senders.get(roles.sample_anchor)
    if anchor_ecu is None:
        return []
    return [n for n in system.signals if n in measured and n in senders and senders[n] != anchor_ecu]


def max_span_us(period_us: int) -> int:
    """The widest gap between the two frames a resampled value is interpolated from: further
    apart, one was lost (1.5 periods).
    """
    return period_us * 3 // 2


def fraction_bits(period_us: int) -> int:
    """FRACTION_BITS, or fewer where the span in microseconds times 2^bits would pass 2^32."""
    bits = FRACTION_BITS
    while bits and max_span_us(period_us) << bits >= 1 << 32:
        bits -= 1
    return bits


def interpolate_raw(t0: int, r0: int, t1: int, r1: int, at: int, period_us: int) -> int | None:
    """The raw value at `at` between frames (t0, r0) and (t1, r1), t0 <= at < t1 in microseconds
    modulo 2^32 (the ECU's clock); None when the span is beyond MAX_SPAN periods (a lost frame).
    The fraction is truncated to fraction_bits, the step rounded half up: integers only, as the C."""
    span, into = (t1 - t0) & 0xFFFFFFFF, (at - t0) & 0xFFFFFFFF
    if span > max_span_us(period_us) or into >= span:
        return None
    bits = fraction_bits(period_us)
    fraction = (into << bits) // span
    return r0 + (((r1 - r0) * fraction + (1 << bits >> 1)) >> bits)


def interpolate_raws(t_us: np.ndarray, raw: np.ndarray, at_us: np.ndarray, period_us: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """interpolate_raw at each instant of `at_us` over one signal's time-sorted frames: (raw
    values, whether each is known), the frames around each instant the last at or before it and
    the first after it."""
    t_us, raw, at_us = (np.asarray(a, np.int64) for a in (t_us, raw, at_us))
    after = np.searchsorted(t_us, at_us, side="right")
    first = (after == 0) & (len(t_us) > 0)  # no frame before the instant yet: the first one after
    ok = (after >= 1) & (after < len(t_us))
    i1, i0 = np.where(ok, after, 0), np.where(ok, after - 1, 0)
    t0, t1, r0, r1 = t_us[i0], t_us[i1], raw[i0], raw[i1]
    span = t1 - t0
    ok &= (span <= max_span_us(period_us)) & (span > 0)
    bits = fraction_bits(period_us)
    fraction = ((at_us - t0) << bits) // np.where(ok, span, 1)
    value = r0 + (((r1 - r0) * fraction + (1 << bits >> 1)) >> bits)
    value = np.where(first, raw[0] if len(raw) else 0, value)
    ok |= first
    return np.where(ok, value, 0), ok


def sampled_before(system) -> dict[str, str]:
    """{signal: reference}: the signal's value for a sample is the one held when the sample's
    first frame of `reference` arrived; a frame of it later in the window counts for the next
    sample. That is the setpoint under a controller that computes on each sensor frame (platform
    controller_trigger = "each_frame"), with its command as the reference: the IDS must see the
    setpoint the controller computed the command with, also when the setpoint's ECU drifts
    against the sensor's and its frames come to arrive after the command. (The sensor frame is
    no better a reference: the controller reads the setpoint when it computes, a little after
    the sensor frame came; a window whose command frame was lost takes every setpoint frame in
    it, which the realistic clock profile shows to be wrong at a step, docs/frames.md.)"""
    roles = system.roles
    if system.platform.controller_trigger == "each_frame" and roles.setpoint and roles.plant_inputs:
        return {roles.setpoint: roles.plant_inputs[0]}
    return {}


def unsure_after_anchor(system) -> list[str]:
    """The sampled_before signals whose frames after the window's first anchor frame the
    controller may not have read (changed_after_anchor): all but the anchor itself, whose
    frames open the windows."""
    return [name for name in sampled_before(system) if name != system.roles.sample_anchor]


def changed_after_anchor(t_us: np.ndarray, raw: np.ndarray, k: np.ndarray, anchor_first_us: np.ndarray) -> np.ndarray:
    """Per sample, whether a frame of a sampled_before signal counted for it came after the
    window's first anchor frame with another raw value than the signal's last frame at or before
    that anchor frame: then the sample's value is missing.

    The controller computes on the sensor frame (the anchor) a little after it came, and sends
    its command after that, so a frame between the two may or may not have been read. The bus
    does not say which: a setpoint step landing there would be judged against the wrong law
    (a drifting supervisor's frames pass the sensor's every few minutes; docs/frames.md). The
    loops that read the signal coast one sample, and the next sample takes the new value, which
    the controller read for certain. A frame that repeats the value read is no ambiguity.

    t_us, raw, k: the signal's frames (any order; k their samples, as `assign` with the
    reference gives them); anchor_first_us: per window its first anchor frame (first_in_window of the
    anchor's frames in their windows, int64 max where none)."""
    t_us, raw, k = (np.asarray(a, np.int64) for a in (t_us, raw, k))
    n = len(anchor_first_us)
    order = np.argsort(t_us, kind="stable")
    t_us, raw, k = t_us[order], raw[order], k[order]
    inside = np.flatnonzero((k >= 0) & (k < n))
    after = inside[t_us[inside] > anchor_first_us[k[inside]]]
    last_before = np.searchsorted(t_us, anchor_first_us[k[after]], side="right") - 1  # at or before the anchor frame
    changed = (last_before >= 0) & (raw[after] != raw[np.maximum(last_before, 0)])
    out = np.zeros(n, bool)
    out[k[after[changed]]] = True
    return out


def taken_frames(k: np.ndarray, first: bool) -> np.ndarray:
    """Of a held signal's frames in time order (k: their samples), the one each sample takes:
    its first, or its last (the platform's ids_sample), as a mask."""
    k = np.asarray(k)
    if not len(k):
        return np.zeros(0, bool)
    change = k[1:] != k[:-1]
    return np.concatenate([[True], change]) if first else np.concatenate([change, [True]])


def first_in_window(t_us: np.ndarray, k: np.ndarray, n: int) -> np.ndarray:
    """Per window, the time of the first of these frames in it (int64 max where none)."""
    first = np.full(n, np.iinfo(np.int64).max, np.int64)
    inside = (k >= 0) & (k < n)
    np.minimum.at(first, k[inside], np.asarray(t_us, np.int64)[inside])
    return first


def assign(t_us: np.ndarray, starts: np.ndarray, ends: np.ndarray, first_reference_us: np.ndarray | None = None
           ) -> np.ndarray:
    """Each frame's sample (-1 before the first window, len(starts) after the last), for frames
    of one signal; with `first_reference_us` (first_in_window of its reference, sampled_before),
    a frame after its window's first reference frame counts for the next sample."""
    t_us = np.asarray(t_us, dtype=np.int64)
    k = np.searchsorted(starts, t_us, side="right").astype(np.int64) - 1
    k[t_us >= ends[-1]] = len(starts)
    if first_reference_us is not None:
        inside = (k >= 0) & (k < len(starts))
        late = np.zeros(len(k), bool)
        late[inside] = t_us[inside] > first_reference_us[k[inside]]
        k[late] += 1
    return k


def samples_of(frame_us: dict[str, np.ndarray], anchor: str, period_us: int, before: dict[str, str]
               ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """The frame clock over a whole log: (window starts, whether each holds an anchor frame,
    {signal: each of its frames' sample}, each window's first anchor frame), from each signal's
    frame times in integer microseconds (the anchor's time-sorted). A frame before the first
    anchor frame gets -1 (the ECU cannot place it yet), one after the last window len(starts);
    `before` is sampled_before."""
    anchor_us = np.asarray(frame_us[anchor], np.int64)
    starts, ends, has = windows(anchor_us, period_us)
    ks = {name: assign(t, starts, ends) for name, t in frame_us.items()}
    anchor_first = first_in_window(anchor_us, ks[anchor], len(starts))
    for name, reference in before.items():
        if name in frame_us and reference in frame_us:
            first = first_in_window(frame_us[reference], ks[reference], len(starts))
            ks[name] = assign(frame_us[name], starts, ends, first)
    for name, t in frame_us.items():
        ks[name][np.asarray(t, np.int64) < anchor_us[0]] = -1
    return starts, has, ks, anchor_first


def correction(dev_us: int) -> int:
    """dev / 2^PLL_SHIFT, truncated toward zero (as C's integer division)."""
    return dev_us // (1 << PLL_SHIFT) if dev_us >= 0 else -((-dev_us) // (1 << PLL_SHIFT))


def guard_us(period_us: int) -> int:
    """The guard before a period's expected anchor frame in which a frame still counts as this
    period's (GUARD of a period).
    """
    return int(round(GUARD * period_us))


class WindowClock:
    """The windows FrameSampler opens, over a log's anchor frames as they come: the first opens
    GUARD before the first anchor frame; `advance` closes the windows that the anchor frames so
    far decide. Run to the end at once it is `windows`."""

    def __init__(self, first_anchor_us: int, period_us: int):
        self.period_us, self.guard_us = period_us, guard_us(period_us)
        self.start, self.length = int(first_anchor_us) - self.guard_us, period_us  # the next window

    def advance(self, anchor_us, horizon_us: int | None = None) -> tuple[list[int], list[bool], int]:
        """Close windows over these time-sorted anchor frames, none before the next window's
        start: (their starts, whether each holds an anchor frame, how many frames they took).
        Without `horizon_us` every window up to the last frame's is closed (the log's end); with
        it, only those that end by it (every frame before it is known) and before a later frame
        (the log goes on past them)."""
        a = np.asarray(anchor_us, dtype=np.int64).tolist()
        starts, has = [], []
        i, n = 0, len(a)
        start, length, guard = self.start, self.length, self.guard_us
        while i < n:
            end = start + length
            if horizon_us is not None and (end > horizon_us or a[-1] < end):
                break
            best = None
            while i < n and a[i] < end:
                dev = a[i] - (start + guard)
                if best is None or abs(dev) < abs(best):
                    best = dev
                i += 1
            starts.append(start)
            has.append(best is not None)
            start, length = end, self.period_us + (correction(best) if best is not None else 0)
        self.start, self.length = start, length
        return starts, has, i


def windows(anchor_us: np.ndarray, period_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start and end of each sample's window in microseconds, whether it holds an anchor frame),
    for time-sorted anchor frame times in integer microseconds: the windows FrameSampler opens on
    the same frames. The last window is the one holding the last anchor frame."""
    a = np.asarray(anchor_us, dtype=np.int64)
    if not a.size:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool)
    clock = WindowClock(int(a[0]), period_us)
    starts, has, _ = clock.advance(a)
    starts = np.array(starts, np.int64)
    return starts, np.append(starts[1:], clock.start), np.array(has, bool)


def to_us(t: np.ndarray) -> np.ndarray:
    """Log times in seconds as the integer microseconds the frame clock counts (rounded)."""
    return np.round(np.asarray(t, dtype=float) * 1e6).astype(np.int64)
