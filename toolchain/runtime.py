"""The IDS as it runs on the ECU, in Python: what `detect`, `monitor` and `replay` drive.

The detector is the reference of the generated C (toolchain.codegen.reference, float32 or fixed point),
so an alarm here is an alarm there. Samples come from a sampled log, or from frames through
FrameSampler, which forms them as the C's ids_on_frame does (and as the log reader does). An
AlarmEvent is reported once the pattern of an alarm is collected and looked up in the table.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from .can_codec import DecodeError, SignalCodec
from .codegen import ReferenceIds, build_config
from .codegen.scaling import encode
from .codegen.reference import ROW_NONE, ROW_PENDING, ROW_UNKNOWN
from .localize.table import reported_attack
from .logs import GUARD
from .system import SystemDescription


@dataclass
class AlarmEvent:
    t: float  # s: the sample at which the first alarm was raised (a loop without a load schedule
    sample: int  # judges that sample itself; a scheduled loop the sample `lead` before it)
    residuals: list[str]  # the residuals that exceeded their thresholds over the pattern window
    load: bool  # the context bit of the pattern (load present)
    row: int | None  # index of the localization row; None: a pattern not in the table
    attack: str  # the row's attack, e.g. "sensor/external"; "unknown pattern"
    target: str | list[str] | None
    klass: str | list[str] | None
    candidates: list[list[str]]  # every (target, class) the row's pattern is produced by

    def to_json(self) -> dict:
        d = asdict(self)
        d["class"] = d.pop("klass")
        return d

    def line(self) -> str:
        where = self.attack if self.row is not None else "pattern not in the localization table"
        return (f"t={self.t:.3f} s  alarm: {', '.join(self.residuals) or '-'}{' (load)' if self.load else ''}"
                f"  -> {where}")


def _one(values: list[str]):
    return values[0] if len(values) == 1 else values


class IdsRuntime:
    """Feed samples in order; collect AlarmEvents."""

    def __init__(self, system: SystemDescription, calibration: str | Path, model: str | Path,
                 localization: str | Path, numeric: str = "float"):
        self.system = system
        self.cfg = build_config(system, calibration, model, localization)
        self.numeric = numeric
        self.ref = ReferenceIds(self.cfg, numeric)
        self.signals = list(system.signals)
        self.times: list[float] = []
        self.events: list[AlarmEvent] = []
        self._alarm_sample: int | None = None
        self.alarm_samples = 0

    def feed(self, values: dict[str, float] | list[float], t: float) -> AlarmEvent | None:
        """One sample (every signal of the system); returns the event this sample completes."""
        if isinstance(values, dict):
            values = [values[n] for n in self.signals]
        if self.numeric == "fixed":
            values = [int(v) for v in encode(self.cfg, [values])[0]]
        self.times.append(t)
        out = self.ref.step(values)
        loops = (1 << len(self.cfg.loops)) - 1
        if out.flags & loops:
            self.alarm_samples += 1
        if out.row == ROW_PENDING and self._alarm_sample is None:
            self._alarm_sample = len(self.times) - 1  # this step: when the IDS knew
        if out.row in (ROW_NONE, ROW_PENDING) or self._alarm_sample is None:
            if out.row == ROW_NONE:
                self._alarm_sample = None
            return None
        k, self._alarm_sample = self._alarm_sample, None
        bits = self.ref.pattern or []
        names = self.cfg.flag_names
        residuals = [names[i] for i in range(len(self.cfg.loops)) if i < len(bits) and bits[i]]
        load = bool(self.cfg.context is not None and bits and bits[-1])
        if out.row == ROW_UNKNOWN:
            event = AlarmEvent(self.times[k], k, residuals, load, None, "unknown pattern", None, None, [])
        else:
            row = self.cfg.rows[out.row]
            attack = reported_attack(row)
            event = AlarmEvent(self.times[k], k, residuals, load, out.row, attack, _one(row["target"]),
                               _one(row["class"]), row["pairs"])
        self.events.append(event)
        return event

    def summary(self) -> dict:
        first = self.events[0] if self.events else None
        return {"alarm": bool(self.events), "first_alarm_t": first.t if first else None,
                "localized": ({"target": first.target, "class": first.klass, "load": first.load}
                              if first and first.row is not None else None),
                "alarms": len(self.events), "samples": len(self.times)}

    def summary_line(self) -> str:
        s = self.summary()
        if not s["alarm"]:
            return f"{s['samples']} samples, no alarm"
        loc = s["localized"]
        where = (f"{'/'.join(loc['target']) if isinstance(loc['target'], list) else loc['target']} "
                 f"({'/'.join(loc['class']) if isinstance(loc['class'], list) else loc['class']})"
                 f"{', under load' if loc['load'] else ''}") if loc else "a pattern not in the table"
        return (f"{s['samples']} samples, {s['alarms']} alarm{'s' if s['alarms'] != 1 else ''}; "
                f"first at t={s['first_alarm_t']:.3f} s, localized: {where}")


def event_json(event: AlarmEvent) -> str:
    return json.dumps(event.to_json())


class FrameSampler:
    """Frames -> samples as the generated ids_on_frame forms them: the first anchor frame opens
    period 0 (its window starts GUARD periods before), each signal keeps the last (or first) value
    of a period, a missing frame holds the previous value, and a period closes when a frame of a
    later one arrives. Frames with unknown ids or undecodable payloads are counted and skipped."""

    def __init__(self, system: SystemDescription):
        self.system = system
        self.codec = SignalCodec(system)
        self.period_us = int(round(system.sample_time * 1e6))
        self.guard_us = int(round(GUARD * self.period_us))
        self.anchor_id = system.signals[system.roles.sample_anchor].can_id
        self.last = system.platform.ids_sample == "last"
        self.names = list(system.signals)
        self.held: dict[str, float] = {}
        self.frames_in_period: dict[str, int] = {}
        self.start_us: int | None = None
        self.period = 0
        self.t0 = 0.0
        self.ignored = 0

    def on_frame(self, can_id: int, data: bytes, t: float) -> list[tuple[int, float, dict[str, float]]]:
        """The samples (index, time, values) this frame closes."""
        try:
            values = self.codec.decode(can_id, data)
        except (KeyError, DecodeError, ValueError):
            self.ignored += 1
            return []
        if not values:
            self.ignored += 1
            return []
        t_us = int(round(t * 1e6))
        if self.start_us is None:
            if can_id != self.anchor_id:
                self.ignored += 1
                return []
            self.start_us, self.t0 = t_us - self.guard_us, t
        if t_us < self.start_us:
            self.ignored += 1
            return []
        out = []
        while t_us - self.start_us >= self.period_us:
            out += self._close()
        for name, v in values.items():
            if self.last or not self.frames_in_period.get(name):
                self.held[name] = v
            self.frames_in_period[name] = self.frames_in_period.get(name, 0) + 1
        return out

    def flush(self) -> list[tuple[int, float, dict[str, float]]]:
        """The open period, at the end of a log."""
        return self._close() if self.start_us is not None else []

    def _close(self) -> list[tuple[int, float, dict[str, float]]]:
        out = []
        if all(n in self.held for n in self.names):
            out.append((self.period, self.t0 + self.period * self.system.sample_time, dict(self.held)))
        self.frames_in_period = {}
        self.period += 1
        self.start_us += self.period_us
        return out
