"""Frames -> samples as the generated ids_on_frame forms them (toolchain.frameclock's rules, frame by
frame), with the timing residuals judged on the way (toolchain.timing): what `detect`, `monitor`,
the red team and the localization's timing column feed the IDS with."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from .can_codec import CAN_ERR_FLAG, DecodeError, FrameRejected, SignalCodec
from .frameclock import GAP_SAMPLES, correction, guard_us, interpolate_raw, interpolated, sampled_before, unsure_after_anchor
from .system import SystemDescription
from .timing import MessageTiming, TimingMonitor

__all__ = ["FrameSampler", "Sample"]


@dataclass
class Sample:
    """One period's sample as ids_on_frame forms it; `restart`: the IDS starts afresh before it
    (the C's ids_restart: a time jump, or more than GAP_SAMPLES samples without an anchor frame)."""

    index: int
    t: float
    values: dict[str, float]
    restart: bool = False
    timing: int = 0  # the timing flags raised since the sample before (toolchain.timing.flag_bit)
    timing_t: float = 0.0  # ... and when the first of them was (log time, s): what a timing alarm reports


def _wrap(us: int) -> int:
    return us & 0xFFFFFFFF


class FrameSampler:
    """Frames -> samples exactly as the generated ids_on_frame forms them, in its uint32
    microseconds, on the frame clock (toolchain.frameclock): the first anchor frame opens period
    0, and each window's phase follows the anchor's clock; each signal keeps the last (or first)
    value of a period; a signal without a frame in a period is missing there (a lost frame is a
    missing value, not a stale one: the loops that read it coast, and a period without an anchor
    frame is a missing sample); a period closes when a frame of a later one arrives. A frame up to a period late is
    ignored; an anchor frame after a clock jump back or forward beyond GAP_SAMPLES periods
    restarts the IDS there (another frame is ignored), and more than GAP_SAMPLES samples in a row
    without an anchor frame restart it at the next anchor frame. Frames of no DBC message
    (unknown id, frame format, length) are counted by reason and skipped. Work per frame is at
    most GAP_SAMPLES + 2 samples."""

    def __init__(self, system: SystemDescription, timing: list[MessageTiming] | None = None,
                 max_bus_errors: int | None = None):
        self.system = system
        self.codec = SignalCodec(system)
        # the timing residuals: judged on every decoded frame of a monitored message, before the
        # frame clock places it, and on each window's close; they outlive a restart (a gap is what
        # they see) and their flags go with the next sample stepped
        self.timing = TimingMonitor(timing or [], max_bus_errors)
        self.timing_pending = 0
        self.timing_t = 0.0  # when the first pending flag was raised (log time, s)
        self._frame_t: float | None = None  # the frame being placed (None: the log's end)
        self._last_seen = 0.0  # the latest frame time seen (any id): how far a log is known at its end
        self.timing_samples = 0  # samples stepped with a timing flag
        self.period_us = int(round(system.sample_time * 1e6))
        self.guard_us = guard_us(self.period_us)
        self.gap_us = (GAP_SAMPLES + 2) * self.period_us
        self.anchor = system.roles.sample_anchor
        self.last = system.platform.ids_sample == "last"
        self.names = list(system.signals)
        self.before = sampled_before(system)  # signal -> reference: a frame after the reference's counts next
        self.unsure_signals = unsure_after_anchor(system)  # ... and one after the anchor's may not have been read
        self.resampled = interpolated(system)  # at each sample's instant, from the frames around it
        self.held_names = [n for n in self.names if n not in self.resampled]
        self.ignored: dict[str, int] = {}
        self.restarts = 0
        self.missing_samples = 0
        self._fresh()
        self.period = 0
        self.t0: float | None = None

    def _fresh(self) -> None:
        self.held: dict[str, float] = {}
        self.frames_in_period: dict[str, int] = {}
        self.start_us: int | None = None
        self.length_us = self.period_us  # this window's: a period plus the phase correction
        self.best_dev: int | None = None  # the anchor frame nearest the expected instant, its deviation
        self.pending: dict[str, float] = {}  # frames of the next sample (sampled_before), their value
        self.pending_frames: dict[str, int] = {}
        # sampled_before signals (frameclock.changed_after_anchor): each one's last raw value, the
        # one at or before this window's first anchor frame (at its time), and whether a frame
        # after that anchor frame counted for this sample with another (the value is then missing)
        self.last_raw: dict[str, int] = {}
        self.anchor_first_us: int | None = None
        self.raw_at_anchor: dict[str, int] = {}
        self.unsure: set[str] = set()
        self.missing_run = 0
        self._restart_next = self.restarts > 0
        # resampled signals (frameclock.interpolated): each one's last frame (t_us, raw), and per
        # tracked sample (the open window's, and the one staged until its next frames came) the
        # frames around its instant: (the frame before or None, the first after)
        self.prev: dict[str, tuple[int, int]] = {}
        self.open_instant = 0
        self.open_around: dict[str, tuple] = {}
        self.staged: Sample | None = None
        self.staged_instant = 0
        self.staged_around: dict[str, tuple] = {}

    def _ignore(self, reason: str) -> list:
        self.ignored[reason] = self.ignored.get(reason, 0) + 1
        return []

    @property
    def frames_ignored(self) -> int:
        """Frames skipped: ids the DBC lacks, error and remote frames."""
        return sum(self.ignored.values())

    def on_frame(self, key: int, data: bytes, t: float, fd: bool = False) -> list[Sample]:
        """The samples this frame closes. key: the id, bit 31 set for a 29-bit one; CAN_ERR_FLAG
        set: an error frame (counted by the timing residuals, then ignored)."""
        self._last_seen = t  # the latest time the log is known to: a silence is judged up to it at its end
        if key & CAN_ERR_FLAG:
            self._note_timing(self.timing.on_error(), t)
            return self._ignore("error frame")
        try:
            values = self.codec.decode(key, data, fd)
        except FrameRejected as exc:
            return self._ignore(exc.reason)
        except (DecodeError, ValueError):
            return self._ignore("does not decode")
        if not values:
            return self._ignore("not a system signal")
        t_us = _wrap(int(round(t * 1e6)))
        self._frame_t = t  # when what this frame closes is known
        self._note_timing(self.timing.on_frame(key, t_us), t)
        out: list[Sample] = []
        if self.start_us is not None:
            since = _wrap(t_us - self.start_us)
            back = since >= 0x80000000
            if back and 0x100000000 - since <= self.period_us:
                return self._ignore("late")
            if back or since >= self.gap_us:  # the clock jumped back, or beyond the gap bound:
                if back:  # nothing the timing residuals measured before holds across it (a silence does)
                    self.timing.reset()
                if self.anchor not in values:
                    return self._ignore("out of time")  # a lone frame is ignored, an anchor frame restarts
                out += self._close()
                out += self._restart()
            else:
                while since >= self.length_us:
                    out += self._close()
                    if self.missing_run > GAP_SAMPLES:
                        out += self._restart()
                        break
                    since = _wrap(t_us - self.start_us)  # windows are contiguous: still >= 0
        if self.start_us is None:
            if self.anchor not in values:
                return out + self._ignore("before the first sample")
            self.start_us = _wrap(t_us - self.guard_us)
            self.open_instant = t_us
            if self.t0 is None:
                self.t0 = t
            self._sample_t = t  # the current sample's instant in log time (follows the anchor's clock)
        if self.anchor in values:
            if self.anchor_first_us is None:
                self.anchor_first_us = t_us
                self.raw_at_anchor = dict(self.last_raw)
            dev = _wrap(t_us - self.start_us - self.guard_us)
            dev = dev - 0x100000000 if dev >= 0x80000000 else dev
            if self.best_dev is None or abs(dev) < abs(self.best_dev):
                self.best_dev = dev
        for name, v in values.items():
            if name in self.resampled:
                self._note_around(name, t_us, self.codec.raw(name, v))
                self.frames_in_period[name] = self.frames_in_period.get(name, 0) + 1
                continue
            unsure = name in self.unsure_signals
            if unsure:  # its last value, whichever sample it counts for
                raw = self.last_raw[name] = self.codec.raw(name, v)
            if name in self.before and self.frames_in_period.get(self.before[name]):
                if self.last or not self.pending_frames.get(name):  # after the reference: the next sample's
                    self.pending[name] = v
                self.pending_frames[name] = self.pending_frames.get(name, 0) + 1
                continue
            if unsure and self.anchor_first_us is not None:  # this sample's, after its first anchor frame: read or not?
                if 0 < _wrap(t_us - self.anchor_first_us) < 0x80000000:
                    if name in self.raw_at_anchor and raw != self.raw_at_anchor[name]:
                        self.unsure.add(name)
                else:  # logged at or before the anchor frame's time
                    self.raw_at_anchor[name] = raw
            if self.last or not self.frames_in_period.get(name):
                self.held[name] = v
            self.frames_in_period[name] = self.frames_in_period.get(name, 0) + 1
        return out

    def run(self, frames) -> Iterator[Sample]:
        """Every sample of (key, data, t) frames in arrival order, the log's end included."""
        for key, data, t in frames:
            yield from self.on_frame(key, data, t)
        yield from self.flush()

    def flush(self) -> list[Sample]:
        """The open period, at the end of a log (and the one staged before it)."""
        self._frame_t = None
        return self._close() + self._step_staged() if self.start_us is not None else []

    def _restart(self) -> list[Sample]:
        out = self._step_staged()
        self.restarts += 1
        self._fresh()
        return out

    def _note_around(self, name: str, t_us: int, raw: int) -> None:
        """A resampled signal's frame: the first after a tracked sample's instant completes the
        frames around it."""
        for instant, around in ((self.staged_instant, self.staged_around if self.staged else None),
                                (self.open_instant, self.open_around)):
            if around is not None and name not in around and 0 < _wrap(t_us - instant) < 0x80000000:
                around[name] = (self.prev.get(name), (t_us, raw))
        self.prev[name] = (t_us, raw)

    def _step_staged(self) -> list[Sample]:
        """The staged sample, its resampled signals interpolated at its instant (missing where a
        frame around it is lost); dropped while one of them never had a value, as the reader drops it."""
        sample, self.staged = self.staged, None
        if sample is None:
            return []
        for name in self.resampled:
            before, after = self.staged_around.get(name, (None, None))
            if after is None:
                raw = None
            elif before is None:  # its first frame came after the instant: it stands in
                raw = after[1]
            else:
                raw = interpolate_raw(before[0], before[1], after[0], after[1], self.staged_instant, self.period_us)
            if raw is None:
                sample.values[name] = float("nan")
            else:
                sample.values[name] = self.held[name] = self.codec.value(name, raw)
        if all(n in self.held for n in self.resampled):
            return [self._stepped(sample)]
        self._restart_next = self._restart_next or sample.restart
        return []

    def _note_timing(self, flags: int, t: float) -> None:
        """Timing flags raised at log time t (a frame's, or a window's end): pending for the next
        sample stepped, which tells when the first of them was raised."""
        if flags:
            if not self.timing_pending:
                self.timing_t = t
            self.timing_pending |= flags

    def _stepped(self, sample: Sample) -> Sample:
        """The sample as the IDS steps it, with the timing flags raised since the one before."""
        sample.timing, sample.timing_t, self.timing_pending = self.timing_pending, self.timing_t, 0
        self.timing_samples += bool(sample.timing)
        return sample

    def _close(self) -> list[Sample]:
        out = []
        # a silence is known when the window closes: at the frame that closes it. At a log's end
        # (flush) the log says nothing past its last frame, so a silence is judged up to that
        # frame only: the ECU, which never flushes, judges it when its window closes
        if self._frame_t is None:
            end = _wrap(int(round(self._last_seen * 1e6)))
            window_end = _wrap(self.start_us + self.length_us)
            now = end if _wrap(window_end - end) < 0x80000000 else window_end
            self._note_timing(self.timing.at(now), self._last_seen)
        else:
            self._note_timing(self.timing.at(_wrap(self.start_us + self.length_us)), self._frame_t)
        no_anchor = not self.frames_in_period.get(self.anchor)
        if no_anchor:
            self.missing_samples += 1
        if self.resampled:
            out += self._step_staged()
        if all(n in self.held for n in self.held_names):  # every signal has had a frame
            # a signal without a frame this period is missing (a lost frame): the loops that read it coast
            values = {n: self.held[n] if self.frames_in_period.get(n) and n not in self.unsure else float("nan")
                      for n in self.held_names}
            sample = Sample(self.period, self._sample_t, values, self._restart_next)
            self._restart_next = False
            if self.resampled:  # stepped once the frames after its instant came
                self.staged, self.staged_instant, self.staged_around = sample, self.open_instant, self.open_around
            else:
                out.append(self._stepped(sample))
        self.open_around = {}
        self.anchor_first_us, self.unsure = None, set()
        self.frames_in_period = dict(self.pending_frames)
        self.held.update(self.pending)
        self.pending, self.pending_frames = {}, {}
        self.period += 1
        self.start_us = _wrap(self.start_us + self.length_us)
        self.open_instant = _wrap(self.start_us + self.guard_us)
        self._sample_t += self.length_us / 1e6
        self.length_us = self.period_us + (correction(self.best_dev) if self.best_dev is not None else 0)
        self.best_dev = None
        self.missing_run = self.missing_run + 1 if no_anchor else 0
        return out

    def report(self) -> dict:
        """What the sampler left out or could not form, for the summary."""
        return {"frames_ignored": dict(sorted(self.ignored.items())), "missing_samples": self.missing_samples,
                "restarts": self.restarts, "timing_samples": self.timing_samples}
