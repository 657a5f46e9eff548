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
from .system import SystemDescription

__all__ = ["ATTACKS", "OfflineAttack", "tamper"]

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
    db = system.load_dbc()
    message = next(m for m in db.messages if frame_key(m.frame_id, m.is_extended_frame) == frame_key(sig.can_id, sig.extended))
    if message.is_multiplexed():
        raise InputError("attack", f"{message.name} is multiplexed: offline attacks take plain messages")
    field = message.get_signal_by_name(sig.dbc_signal)
    mask, lo_raw, hi_raw = _field(message, field)
    scale, offset = float(field.scale), float(field.offset)
    if field.minimum is not None:
        lo_raw = max(lo_raw, int(np.ceil((field.minimum - offset) / scale - 1e-9)))
    if field.maximum is not None:
        hi_raw = min(hi_raw, int(np.floor((field.maximum - offset) / scale + 1e-9)))
    t0 = float(frames["t"].iloc[0])
    ours = np.flatnonzero((frames["can_id"].to_numpy() == sig.can_id) & (frames["extended"].to_numpy() == sig.extended))
    t = frames["t"].to_numpy()[ours] - t0
    values = np.array([message.decode(frames["data"].iat[i], decode_choices=False, scaling=True,
                                      allow_truncated=True)[sig.dbc_signal] for i in ours], float)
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
