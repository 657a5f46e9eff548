"""The IDS as it runs on the ECU, in Python: what `detect`, `monitor` and `replay` drive.

The detector is the reference of the generated C (toolchain.codegen.reference, float32 or fixed point),
so an alarm here is an alarm there. Samples come from a sampled log, or from frames through
FrameSampler, which forms them as the C's ids_on_frame does (and as the log reader does). An
AlarmEvent is reported once the pattern of an alarm is collected and looked up in the table.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .can_codec import frame_key, key_text
from .canlog import FrameStream, is_can_log
from .codegen import build_config, reference_ids
from .codegen.reference import ROW_NONE, ROW_NOT_LOCALIZED, ROW_PENDING, ROW_UNKNOWN
from .codegen.scaling import as_decoded, encode
from .errors import InputError
from .localize.table import reported_attack
from .logs import read_log
from .sampler import FrameSampler, Sample
from .system import SystemDescription
from .timing import BUS_ERRORS_BIT, KINDS, flag_bit, flag_names, narrowed_pair, sender_roles

__all__ = ["NOT_LOCALIZED", "AlarmEvent", "FrameSampler", "IdsRuntime", "Sample", "event_json", "frame_events",
           "log_events"]

NOT_LOCALIZED = "not localized"  # an alarm of an IDS built without a localization table
TIMING_WORDS = {"extra": "frames of {} too soon (injected)", "missing": "frames of {} missing (suppressed)",
                "phase": "frames of {} off their sender's clock (another sender)",
                "rate": "frames of {} on another clock rate (another ECU's crystal)"}


@dataclass
class AlarmEvent:
    """One localized alarm of `idtool detect`/`monitor`: when, the residuals that crossed, the
    load bit and the table's row and attack.
    """

    t: float  # s: the sample at which the first alarm was raised (a loop without a load schedule
    sample: int  # judges that sample itself; a scheduled loop the sample `lead` before it)
    residuals: list[str]  # the residuals that exceeded their thresholds over the pattern window
    load: bool  # the context bit of the pattern (load present)
    row: int | None  # index of the localization row; None: a pattern not in the table, or no table
    attack: str  # the row's attack, e.g. "sensor/external"; "unknown pattern"; "not localized" (no table)
    target: str | list[str] | None
    klass: str | list[str] | None
    candidates: list[list[str]]  # every (target, class) the row's pattern is produced by
    kind: str = "residual"  # "timing": frames of a message came too soon, too late or off their sender's clock
    pair: int | None = None  # the row's pair the frame timing narrowed it to (timing.narrowed_pair; the C's out.pair - 1)

    def to_json(self) -> dict:
        """The event as `idtool detect --json` writes it."""
        d = asdict(self)
        d["class"] = d.pop("klass")
        return d

    def line(self) -> str:
        """The event as `idtool detect` prints it."""
        where = (self.attack if self.row is not None or self.attack == NOT_LOCALIZED or self.kind == "timing"
                 else "pattern not in the localization table")
        return (f"t={self.t:.3f} s  alarm: {', '.join(self.residuals) or '-'}{' (load)' if self.load else ''}"
                f"  -> {where}")


def _one(values: list[str]):
    return values[0] if len(values) == 1 else values


class IdsRuntime:
    """Feed samples in order; each completed alarm comes back as an AlarmEvent. Its memory does
    not grow with the samples or the alarms (the monitor runs for days): it keeps counts, the
    first event and the pending alarm's instant."""

    def __init__(self, system: SystemDescription, calibration: str | Path, model: str | Path,
                 localization: str | Path | None, numeric: str = "float"):
        self.system = system
        self.cfg = build_config(system, calibration, model, localization)
        self.numeric = numeric
        self.ref = reference_ids(self.cfg, numeric)
        self.signals = list(system.signals)
        self.samples = 0  # samples fed
        self.log_sampler: FrameSampler | None = None  # the CAN log's sampler, after log_events or frame_events
        self.alarms = 0  # alarm events completed
        self.first_event: AlarmEvent | None = None
        self._alarm: tuple[int, float] | None = None  # (sample, t) of the pending alarm: when the IDS knew
        self.alarm_samples = 0
        self.timing_alarms = 0  # timing alarm events
        # a timing alarm's target: the role of the ECU that sends the message (its victim)
        self._targets = sender_roles(system, self.cfg.timing)
        self._last_timing = 0  # the timing flags of the sample before
        self._recent_timing: list[tuple[int, set[str]]] = []  # (sample, targets) of the recent timing alarms

    def sampler(self) -> FrameSampler:
        """A FrameSampler that judges the calibration's timing residuals, to feed this IDS with."""
        return FrameSampler(self.system, self.cfg.timing, self.cfg.max_bus_errors)

    def feed(self, values: dict[str, float] | list[float], t: float, restart: bool = False,
             decoded: bool = False) -> AlarmEvent | None:
        """One sample (every signal of the system); returns the event this sample completes.
        restart: the IDS starts afresh first (FrameSampler's Sample.restart, the C's ids_restart);
        decoded: the values are ECU values already (scaling.as_decoded)."""
        if restart:
            self.ref = reference_ids(self.cfg, self.numeric)
            self._alarm = None
        if isinstance(values, dict):
            values = [values[n] for n in self.signals]
        if self.numeric == "fixed" and not decoded:
            values = [int(v) for v in encode(self.cfg, [values])[0]]
        self.samples += 1
        out = self.last_output = self.ref.step(values)
        loops = (1 << len(self.cfg.loops)) - 1
        if out.flags & loops:
            self.alarm_samples += 1
        if out.row == ROW_PENDING and self._alarm is None:
            self._alarm = (self.samples - 1, t)  # this step: when the IDS knew
        if out.row in (ROW_NONE, ROW_PENDING) or self._alarm is None:
            if out.row == ROW_NONE:
                self._alarm = None
            return None
        (k, t_alarm), self._alarm = self._alarm, None
        bits = self.ref.pattern or []
        names = self.cfg.flag_names
        residuals = [names[i] for i in range(len(self.cfg.loops)) if i < len(bits) and bits[i]]
        load = bool(self.cfg.context is not None and bits and bits[-1])
        if out.row in (ROW_UNKNOWN, ROW_NOT_LOCALIZED):
            attack = "unknown pattern" if out.row == ROW_UNKNOWN else NOT_LOCALIZED
            event = AlarmEvent(t_alarm, k, residuals, load, None, attack, None, None, [])
        else:
            row = self.cfg.rows[out.row]
            pairs = [list(p) for p in row["pairs"]]
            # the timing residuals tell an external attack (frames on the network) from an internal
            # one the pattern alone cannot: a timing alarm on the target's own messages within
            # the pattern's window narrows an ambiguous row to its external pair
            narrowed = narrowed_pair(pairs, self._timing_targets_since(k))
            if narrowed is not None:
                pairs = [pairs[narrowed]]
            attack = (reported_attack(row) if narrowed is None else f"{pairs[0][0]}/{pairs[0][1]} (frame timing)")
            event = AlarmEvent(t_alarm, k, residuals, load, out.row, attack, _one([p[0] for p in pairs]) if
                               len(pairs) == 1 else _one(row["target"]), _one([p[1] for p in pairs]) if
                               len(pairs) == 1 else _one(row["class"]), pairs, pair=narrowed)
        self.alarms += 1
        self.first_event = self.first_event or event
        return event

    def _timing_targets_since(self, k: int) -> set[str]:
        """The targets of the timing alarms raised from PATTERN_WINDOW samples before sample k on."""
        return {target for at, targets in self._recent_timing if at >= k - self.cfg.pattern_window for target in targets}

    def feed_sample(self, sample: "Sample") -> list[AlarmEvent]:
        """A sample formed from frames, its values decoded from their raw fields as the C does:
        the events it completes, its timing alarm first (toolchain.timing)."""
        # a timing alarm is reported when a flag comes that the sample before did not carry (a
        # masquerade raises its flags every sample: one event while it lasts); each sample counts
        fresh = sample.timing & ~self._last_timing
        self._last_timing = sample.timing
        events = [self._timing_event(sample, fresh)] if fresh else []
        values = as_decoded(self.cfg, [sample.values[n] for n in self.signals], self.numeric)
        event = self.feed(values, sample.t, sample.restart, decoded=True)
        return events + ([event] if event is not None else [])

    def _timing_event(self, sample: "Sample", flags: int) -> AlarmEvent:
        """A sample's new timing flags as an event: the role of the message's sender is the
        target, external the class (an attacker's frames on the network, or a sender silenced)."""
        messages = self.cfg.timing
        hit = [(j, m, KINDS[k]) for j, m in enumerate(messages) for k in range(len(KINDS)) if flags & flag_bit(j, k)]
        targets = list(dict.fromkeys(self._targets[j] for j, _, _ in hit))
        words = [TIMING_WORDS[kind].format(m.signals[0]) for _, m, kind in hit]
        if flags & BUS_ERRORS_BIT:  # error frames name no sender: the bus
            targets.append("bus")
            words.append("error frames on the bus (a sender driven bus-off)")
        attack = "network: " + "; ".join(words)
        event = AlarmEvent(sample.timing_t, self.samples, flag_names(messages, flags), False, None, attack,
                           _one(targets), "external", [[t, "external"] for t in targets], kind="timing")
        self.alarms += 1
        self.timing_alarms += 1
        self.first_event = self.first_event or event
        self._recent_timing = [(at, ts) for at, ts in self._recent_timing if at >= self.samples - 4 * self.cfg.pattern_window]
        self._recent_timing.append((self.samples, set(targets)))
        return event

    def summary(self, sampler: "FrameSampler | None" = None) -> dict:
        """What the run found: the first alarm, its localization, and the counts."""
        first = self.first_event
        out = {"alarm": first is not None, "first_alarm_t": first.t if first else None,
               "localized": ({"target": first.target, "class": first.klass, "load": first.load}
                             if first and (first.row is not None or first.kind == "timing") else None),
               "alarms": self.alarms, "timing_alarms": self.timing_alarms, "samples": self.samples}
        if not self.cfg.localized:
            out["not_localized"] = True
            out["first_alarm_residuals"] = first.residuals if first else None
        return out | (sampler.report() if sampler is not None else {})

    def summary_line(self, sampler: "FrameSampler | None" = None) -> str:
        """The summary as `idtool detect` prints it, with the bus's counts where frames were read."""
        s = self.summary()
        bus = ""
        if sampler is not None:
            r = sampler.report()
            parts = [f"{n} frames ignored ({', '.join(f'{k}: {v}' for k, v in r['frames_ignored'].items())})"
                     for n in [sum(r["frames_ignored"].values())] if n]
            parts += [f"{r['missing_samples']} samples without an anchor frame (coasted)"] if r["missing_samples"] else []
            parts += [f"{r['restarts']} restarts (time jumps or gaps)"] if r["restarts"] else []
            parts += [f"{r['timing_samples']} samples with a timing alarm"] if r.get("timing_samples") else []
            bus = "; " + "; ".join(parts) if parts else ""
        if not s["alarm"]:
            return f"{s['samples']} samples, no alarm{bus}"
        loc = s["localized"]
        if self.first_event.kind == "timing":
            target = self.first_event.target
            where = (f"{'/'.join(target) if isinstance(target, list) else target} (external), "
                     f"{self.first_event.attack.removeprefix('network: ')} (frame timing)")
        elif not self.cfg.localized:
            where = f"not localized (no localization table), residuals {', '.join(self.first_event.residuals) or '-'}"
        elif loc is None:
            where = "a pattern not in the table"
        else:
            where = (f"{'/'.join(loc['target']) if isinstance(loc['target'], list) else loc['target']} "
                     f"({'/'.join(loc['class']) if isinstance(loc['class'], list) else loc['class']})"
                     f"{', under load' if loc['load'] else ''}")
        return (f"{s['samples']} samples, {s['alarms']} alarm{'s' if s['alarms'] != 1 else ''}; "
                f"first at t={s['first_alarm_t']:.3f} s, localized: {where}{bus}")


def event_json(event: AlarmEvent) -> str:
    """An alarm event as one JSON line (`--json`)."""
    return json.dumps(event.to_json())


def log_events(ids: IdsRuntime, path: str | Path, channel: str | None = None) -> Iterator[AlarmEvent]:
    """The IDS's alarms over a log, as they come, as the ECU raises them: a CAN log sampled frame
    by frame (its error frames kept: the timing residuals count them), a CSV log sample by
    sample. ids.log_sampler is the CAN log's FrameSampler afterwards (None for a CSV), for
    ids.summary.

    Raises
    ------
    InputError
        When no frame of the system, or no complete sample, is in the log."""
    ids.log_sampler = None
    if is_can_log(path):
        sampler = ids.log_sampler = ids.sampler()
        known = sorted({sampler.codec.signal_key(n) for n in ids.system.signals})
        seen = 0
        for block in FrameStream(path, channel, keep_errors=True):  # in the log's order, as the ECU receives them
            seen += int(np.isin(block.key, known).sum())
            for i, (key, t, fd) in enumerate(zip(block.key.tolist(), block.t.tolist(), block.fd.tolist())):
                for sample in sampler.on_frame(key, block.data(i), t, fd):
                    yield from ids.feed_sample(sample)
        if not seen:
            raise InputError(path, f"no frame of system {ids.system.name!r} in the log (ids "
                                   f"{', '.join(key_text(k) for k in known)}): a log of another system?")
        for sample in sampler.flush():
            yield from ids.feed_sample(sample)
    else:
        table = read_log(path, ids.system).samples
        for t, row in zip(table["t"].tolist(), table[ids.signals].itertuples(index=False, name=None)):
            if (event := ids.feed(list(row), t)) is not None:
                yield event
    if not ids.samples:
        raise InputError(path, "no complete sample (every signal of the system) in the log")


def frame_events(ids: IdsRuntime, frames) -> list[AlarmEvent]:
    """The IDS's alarms over a frame table (canlog.read_frames, or one tamper.tamper changed);
    ids.log_sampler is its FrameSampler afterwards."""
    sampler = ids.log_sampler = ids.sampler()
    keys = [frame_key(int(i), bool(e)) for i, e in zip(frames["can_id"], frames["extended"])]
    events = []
    for key, data, t, fd in zip(keys, frames["data"], frames["t"].tolist(), frames["fd"]):
        for sample in sampler.on_frame(key, data, t, bool(fd)):
            events += ids.feed_sample(sample)
    for sample in sampler.flush():
        events += ids.feed_sample(sample)
    return events
