"""Offline attacks on a recorded CAN log: what an attacker on the bus would make of it.

A real log of a system nobody simulates is the best evidence of what the IDS catches there, and
the attacks it holds (if any) are few. So the attacks of the sensor-consistency literature are
applied to the log itself: the attacked signal is changed in its own frames, bit for bit in its
DBC field (cantools' layout), and every other bit, frame and time stays as recorded:

- ``bias``: `magnitude` added to the signal;
- ``freeze``: the value at the attack's first frame held;
- ``ramp``: `magnitude` per second added, from 0 at the start;
- ``replay``: the signal's values from `magnitude` seconds earlier played again.

Values are clamped to the DBC range and rounded to the field's grid, as a sender would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .can_codec import frame_key
from .errors import InputError
from .runtime import frame_events
from .system import SystemDescription

__all__ = ["ATTACKS", "OfflineAttack", "first_alarm_after", "smallest_detected", "tamper"]

ATTACKS = ("bias", "freeze", "ramp", "replay")


@dataclass(frozen=True)
class OfflineAttack:
    """One attack on one signal of a log, from `start` to `end` (s, in the log's own time)."""

    signal: str
    kind: str
    start: float
    end: float
    magnitude: float = 0.0  # bias: the offset; ramp: per second; replay: how far back (s); freeze: unused

    def label(self, unit: str = "") -> str:
        """The attack in a few words, for tables."""
        unit = f" {unit}" if unit else ""
        what = {"bias": f"{self.magnitude:+g}{unit}", "ramp": f"{self.magnitude:+g}{unit}/s",
                "replay": f"of {self.magnitude:g} s before", "freeze": "at its first value"}[self.kind]
        return f"{self.signal} {self.kind} {what}"


def _message_of(system: SystemDescription, name: str):
    """The DBC message (cantools) that carries system signal `name`, and the signal in it."""
    sig = system.signals[name]
    key = frame_key(sig.can_id, sig.extended)
    message = next(m for m in system.load_dbc().messages if frame_key(m.frame_id, m.is_extended_frame) == key)
    return message, message.get_signal_by_name(sig.dbc_signal)


def _values(frames: pd.DataFrame, system: SystemDescription, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(frame indices, values) of signal `name` in a frame table, decoded as the IDS decodes them."""
    sig = system.signals[name]
    message, field = _message_of(system, name)
    ours = np.flatnonzero((frames["can_id"].to_numpy() == sig.can_id) & (frames["extended"].to_numpy() == sig.extended))
    values = np.array([message.decode(frames["data"].iat[i], decode_choices=False, scaling=True,
                                      allow_truncated=True)[field.name] for i in ours], float)
    return ours, values


def _field(message, signal):
    """(mask, raw_lo, raw_hi) of a signal's bits in its message's payload."""
    lo_raw = -(1 << (signal.length - 1)) if signal.is_signed else 0
    hi_raw = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    ones = -1 if signal.is_signed else hi_raw
    zeros = {s.name: 0 for s in message.signals}
    mask = message.encode(zeros | {signal.name: ones}, scaling=False, padding=False, strict=False)
    return int.from_bytes(mask, "big"), lo_raw, hi_raw


def tamper(system: SystemDescription, frames: pd.DataFrame, attack: OfflineAttack) -> tuple[pd.DataFrame, np.ndarray]:
    """The log's frames (canlog.read_frames) with `attack` applied, and where (per frame) a
    frame was changed by it.

    Raises
    ------
    InputError
        For a signal the system does not have, an unknown kind, or a window without its frames.
    """
    if attack.kind not in ATTACKS:
        raise InputError("attack", f"kind must be one of {', '.join(ATTACKS)}, got {attack.kind!r}")
    sig = system.signals.get(attack.signal)
    if sig is None or sig.can_id is None:
        raise InputError("attack", f"{attack.signal!r} is not a CAN signal of system {system.name!r}")
    message, field = _message_of(system, attack.signal)
    if message.is_multiplexed():
        raise InputError("attack", f"{message.name} is multiplexed: offline attacks take plain messages")
    mask, lo_raw, hi_raw = _field(message, field)
    scale, offset = float(field.scale), float(field.offset)
    if field.minimum is not None:
        lo_raw = max(lo_raw, int(np.ceil((field.minimum - offset) / scale - 1e-9)))
    if field.maximum is not None:
        hi_raw = min(hi_raw, int(np.floor((field.maximum - offset) / scale + 1e-9)))
    t0 = float(frames["t"].iloc[0])
    ours, values = _values(frames, system, attack.signal)
    t = frames["t"].to_numpy()[ours] - t0
    hit = (t >= attack.start) & (t < attack.end)
    if not hit.any():
        raise InputError("attack", f"no {message.name} frame between {attack.start:g} s and {attack.end:g} s of the log")
    new = values.copy()
    if attack.kind == "bias":
        new[hit] += attack.magnitude
    elif attack.kind == "ramp":
        new[hit] += attack.magnitude * (t[hit] - attack.start)
    elif attack.kind == "freeze":
        new[hit] = values[np.argmax(hit)]
    else:  # replay: the frame nearest each time `magnitude` earlier
        back = np.searchsorted(t, t[hit] - attack.magnitude)
        if attack.start - attack.magnitude < t[0]:
            raise InputError("attack", f"a replay of {attack.magnitude:g} s from {attack.start:g} s reaches before the log")
        new[hit] = values[np.clip(back, 0, len(values) - 1)]
    out = frames.copy()
    data = out["data"].tolist()
    changed = np.zeros(len(frames), bool)
    n = message.length  # the DBC's bytes; a frame's own length is kept (shorter: the field's bytes it has)
    for i, v in zip(ours[hit], new[hit]):
        raw = int(np.clip(round((v - offset) / scale), lo_raw, hi_raw))
        field_bits = message.encode({s.name: 0 for s in message.signals} | {field.name: raw}, scaling=False,
                                    padding=False, strict=False)
        recorded = data[i]
        payload = (int.from_bytes(recorded[:n].ljust(n, b"\0"), "big") & ~mask) | (int.from_bytes(field_bits, "big") & mask)
        tampered = (payload.to_bytes(n, "big") + recorded[n:])[:len(recorded)]
        changed[i] = tampered != recorded
        data[i] = tampered
    out["data"] = data
    return out, changed


def first_alarm_after(events, t: float, kinds: tuple[str, ...] = ("residual", "timing")) -> float | None:
    """The time of the first of `events` (runtime.AlarmEvent) at or after `t` (log time, s)."""
    times = [e.t for e in events if e.t >= t - 1e-9 and e.kind in kinds]
    return min(times) if times else None


def smallest_detected(system: SystemDescription, make_ids, frames: pd.DataFrame, signal: str, starts: list[float],
                      duration: float, within: int, share: float = 0.95, high: float | None = None,
                      steps: int = 8) -> dict:
    """The smallest bias on `signal` that the IDS detects within `within` samples of its start in
    at least `share` of the attacks started at `starts` (s into the log), each `duration` long:
    bisection between 0 and `high` (default: a tenth of the signal's spread in the log, doubled
    until detected, up to its DBC range). `make_ids()` gives a fresh runtime.IdsRuntime.

    Returns
    -------
    dict
        magnitude (None: not detected within the range), its share of the signal's spread in
        the log, the range tried and the runs per magnitude."""
    t0 = float(frames["t"].iloc[0])
    _, values = _values(frames, system, signal)
    spread = float(np.max(values) - np.min(values)) or 1.0
    _, field = _message_of(system, signal)
    ceiling = (field.maximum - field.minimum) if field.maximum is not None and field.minimum is not None else 100 * spread
    period = system.sample_time

    def detected(magnitude: float) -> float:
        hits = 0
        for start in starts:
            attacked, _ = tamper(system, frames, OfflineAttack(signal, "bias", start, start + duration, magnitude))
            first = first_alarm_after(frame_events(make_ids(), attacked), t0 + start, ("residual",))
            hits += first is not None and first - (t0 + start) <= (within + 0.5) * period
        return hits / len(starts)

    hi = high if high is not None else spread / 10
    while detected(hi) < share:
        if hi >= ceiling:
            return {"magnitude": None, "share_of_spread": None, "spread": spread, "tried_up_to": hi,
                    "runs": len(starts)}
        hi = min(2 * hi, ceiling)
    lo = 0.0
    for _ in range(steps):
        mid = (lo + hi) / 2
        if detected(mid) >= share:
            hi = mid
        else:
            lo = mid
    return {"magnitude": hi, "share_of_spread": hi / spread, "spread": spread, "tried_up_to": None,
            "runs": len(starts), "resolution": hi - lo}
