"""A first system description drafted from a DBC and a log: what `idtool init` writes.

What the files tell is filled in; what only the user knows is left as commented choices:
- from the DBC (cantools): every signal, its unit and range, its message's id; the ECUs (the
  DBC's nodes) with what each sends and receives;
- from a CAN log: which of the DBC's messages the bus carries, each one's period (the median
  gap between its frames), the sample time and the sample anchor (the described message with
  the shortest period: a control loop's sensor frame comes once per period);
- left to the user: the roles (which signal the plant's input, output, setpoint, context) and
  the loops to monitor, with the choices and their consequences explained in the comments.

The draft is refused by `load_system` until the roles and loops are filled in, and the error
names the first key missing.
"""

from __future__ import annotations

import keyword
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .can_codec import message_key
from .canlog import FrameStream
from .errors import InputError
from .pycan import cantools
from .system import ECU_ROLES, SAMPLE_TIME_RANGE

__all__ = ["MIN_FRAMES", "ROLE_HINTS", "MessageSeen", "draft", "guessed_role", "identifier", "messages_seen",
           "round_period"]

MIN_FRAMES = 3  # frames of a message below which its period is not estimated


@dataclass
class MessageSeen:
    """A DBC message as the log carries it."""

    frames: int
    period: float | None  # s: the median gap between its frames


def identifier(text: str, taken: set[str]) -> str:
    """A signal or ECU name as the system description takes it (a C identifier, lower case)."""
    name = re.sub(r"\W+", "_", re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", text), flags=re.ASCII).strip("_").lower() or "signal"
    if name[0].isdigit() or keyword.iskeyword(name):
        name = f"s_{name}"
    base, k = name, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def messages_seen(log: Path, keys: set[int], channel: str | None = None) -> tuple[dict[int, MessageSeen], int]:
    """Per DBC message key, its frames and period in the log; and the frames of other ids."""
    times: dict[int, list[np.ndarray]] = {k: [] for k in keys}
    other = 0
    for block in FrameStream(log, channel):
        known = np.isin(block.key, list(keys))
        other += int((~known).sum())
        for k in np.unique(block.key[known]).tolist():
            times[k].append(block.t[block.key == k])
    seen = {}
    for k, parts in times.items():
        t = np.sort(np.concatenate(parts)) if parts else np.zeros(0)
        if t.size:
            gaps = np.diff(t)
            seen[k] = MessageSeen(len(t), float(np.median(gaps)) if t.size >= MIN_FRAMES else None)
    return seen, other


def round_period(period: float) -> float:
    """A measured period as a system's sample time: whole microseconds, on a round value (10 ms,
    not 10.0031 ms) where one lies within 1 %."""
    for step in (1e-3, 1e-4, 1e-5):
        snapped = round(period / step) * step
        if snapped > 0 and abs(snapped - period) <= 0.01 * period:
            return round(snapped, 6)
    return round(period, 6)


def draft(dbc_path: Path, log: Path | None = None, name: str | None = None, toml_dir: Path | None = None,
          channel: str | None = None) -> str:
    """The text of a commented system TOML for `dbc_path` (and what `log` shows of it), with the
    DBC named relative to `toml_dir` (where the TOML will be written)."""
    dbc_path = Path(dbc_path)
    try:
        db = cantools.database.load_file(str(dbc_path))
    except FileNotFoundError:
        raise InputError(dbc_path, "no such file") from None
    except Exception as exc:  # cantools raises many types for malformed files
        raise InputError(dbc_path, f"not a readable DBC: {exc}") from None
    if not db.messages:
        raise InputError(dbc_path, "the DBC describes no message")
    by_key = {message_key(m): m for m in db.messages}
    seen, other = messages_seen(log, set(by_key), channel) if log is not None else ({}, 0)
    if log is not None and not seen:
        raise InputError(log, f"no frame of a message {dbc_path.name} describes: a log of another bus?")
    try:
        return _draft_text(db, dbc_path, log, name, toml_dir, seen, other, by_key)
    except ValueError as exc:  # toml_string: a name with no TOML form
        raise InputError(dbc_path, f"cannot be written into a TOML draft: {exc}") from None


def _draft_text(db, dbc_path: Path, log: Path | None, name: str | None, toml_dir: Path | None, seen: dict, other: int,
                by_key: dict) -> str:
    """draft's text, once the DBC and the log are read."""
    messages = [m for k, m in by_key.items() if log is None or k in seen]
    anchor_key, sample_time, why_time = _sample_time(messages, seen)
    taken: set[str] = set()
    signal_names = {}  # (message key, DBC signal) -> system signal name
    for m in messages:
        for s in m.signals:
            signal_names[message_key(m), s.name] = identifier(s.name, taken)
    anchor_signals = [signal_names[anchor_key, s.name] for s in by_key[anchor_key].signals] if anchor_key else []
    rel = _relative(dbc_path, toml_dir)
    out = [f"# Drafted by `idtool init` from {comment(dbc_path.name)}" + (f" and {comment(Path(log).name)}" if log else "")
           + ".",
           "# Filled in: the signals, their ids and units, the ECUs from the DBC" +
           (", the sample time and anchor from the log's frame periods." if log else "."),
           "# Yours to fill in: [roles] and [loops] (commented below, with the choices), and each ECU's role.",
           "# Check it with `idtool check --system THIS.toml LOG`; then `idtool pipeline --system THIS.toml`.", "",
           f"name = {toml_string(identifier(name or dbc_path.stem, set()))}",
           f"description = {toml_string(f'{name or dbc_path.stem}: drafted from {dbc_path.name}')}",
           f"sample_time = {sample_time!r:<14} # s: {why_time}",
           f"dbc = {toml_string(rel)}", ""]
    if log is not None:
        out += [f"# In {comment(Path(log).name)}: {sum(v.frames for v in seen.values())} frames of {len(seen)} described "
                f"messages, {other} frames of ids the DBC does not describe (skipped and counted when read).", ""]
    out += ["# One entry per DBC signal. `range` (optional, [lo, hi]) narrows the DBC's limits: identify leaves",
            "# values outside it, and isolated sensor spikes, out of the fits. Delete the signals no loop uses.", ""]
    for m in messages:
        k = message_key(m)
        period = seen[k].period if k in seen else (m.cycle_time / 1000 if m.cycle_time else None)
        where = (f", {seen[k].frames} frames in the log" if k in seen else "")
        out.append(f"# message {comment(m.name)} (id 0x{m.frame_id:X}{', 29-bit' if m.is_extended_frame else ''}"
                   f"{', CAN FD' if m.is_fd else ''}, {m.length} bytes, "
                   + (f"period {period * 1e3:.4g} ms" if period else "period unknown") + f"{where}), sent by "
                   + (comment(", ".join(m.senders)) or "no node") + ("; the sample anchor" if k == anchor_key else ""))
        for s in m.signals:
            lo = "" if s.minimum is None else f"{s.minimum:g}"
            hi = "" if s.maximum is None else f"{s.maximum:g}"
            out += [f"[signals.{signal_names[k, s.name]}]",
                    f"unit = {toml_string(s.unit or '')}" + (f"  # DBC range [{lo}, {hi}]" if lo or hi else ""),
                    f"can_id = 0x{m.frame_id:X}",
                    f"dbc_signal = {toml_string(s.name)}", ""]
    out += _roles_section(list(signal_names.values()), anchor_signals)
    out += _loops_section()
    out += _ecus_section(db, messages, signal_names)
    return "\n".join(out).rstrip() + "\n"


def _sample_time(messages, seen: dict[int, MessageSeen]) -> tuple[int | None, float, str]:
    """(the anchor message's key, the sample time, how it was found)."""
    timed = [(v.period, message_key(m)) for m in messages if (v := seen.get(message_key(m))) and v.period]
    if timed:
        period, key = min(timed)
        if SAMPLE_TIME_RANGE[0] <= period <= SAMPLE_TIME_RANGE[1]:
            return key, round_period(period), (f"the fastest described message's period in the log (median gap "
                                               f"{period * 1e3:.4g} ms); make it your sample anchor's (below)")
    cycles = [(m.cycle_time / 1000, message_key(m)) for m in messages if m.cycle_time]
    if cycles:
        period, key = min(cycles)
        return key, round_period(period), "the DBC's shortest cycle time (GenMsgCycleTime): check it"
    return None, 0.01, "a GUESS (no log and no cycle time in the DBC): set the loop's period"


def _roles_section(names: list[str], anchor_signals: list[str]) -> list[str]:
    listed = ", ".join(map(toml_string, names))
    anchor = toml_string(anchor_signals[0]) if anchor_signals else '"..."'
    return ["# What each signal is, among: " + listed + ".",
            "# - plant_inputs: what drives the plant (a command, a PWM, a torque request); plant_outputs: what a",
            "#   sensor measures of it. Both are required.",
            "# - setpoint: the reference a controller tracks (leave it out for an open-loop system).",
            "# - context: a sensor that tells a load or disturbance apart from an attack (optional).",
            "# - sample_anchor: the signal whose frame marks each sample (default: the first plant output). The",
            "#   log suggests " + anchor + ": its message comes once per sample time.",
            "#[roles]", "#plant_inputs = [\"...\"]", "#plant_outputs = [\"...\"]", "#setpoint = \"...\"",
            "#context = [\"...\"]", f"#sample_anchor = {anchor}", ""]


def _loops_section() -> list[str]:
    return ["# The residual generators the IDS runs, one per relation you trust between signals:",
            "# - kind = \"plant\": inputs -> outputs of the plant (the paper's r_speed);",
            "# - kind = \"controller\": [setpoint, measured output] -> command, the controller's law (r_ctrl);",
            "# - kind = \"context\": inputs -> the context sensor (r_DC).",
            "# Without a controller loop the IDS watches the plant alone; several plant loops may relate",
            "# redundant sensors (a vehicle's speed against its wheel speeds).",
            "#[loops.plant]", "#kind = \"plant\"", "#inputs = [\"...\"]", "#outputs = [\"...\"]", ""]


def _ecus_section(db, messages, signal_names: dict) -> list[str]:
    """The DBC's nodes, each sending its messages' signals and receiving those it is a receiver of."""
    nodes = [n.name for n in db.nodes] or sorted({s for m in messages for s in m.senders})
    out = ["# Who sends and receives what (from the DBC's nodes). An ECU's role decides the attack points",
           "# localization tells apart; a context sensor's role is context_sensor.", ""]
    if not any(node in m.senders or any(node in s.receivers for s in m.signals) for node in nodes for m in messages):
        return out + ["# The DBC names no node that sends or receives these messages: list the ECUs here, or leave",
                      "# the table empty (then the localization cannot tell an ECU's attack from another's).", "[ecus]"]
    taken: set[str] = set()
    for node in nodes:
        sends = [signal_names[message_key(m), s.name] for m in messages if node in m.senders for s in m.signals]
        receives = [signal_names[message_key(m), s.name] for m in messages for s in m.signals
                    if node in s.receivers and node not in m.senders]
        if not sends and not receives:
            continue
        guess = guessed_role(node)
        role = (f'role = "{guess}"  # guessed from the name; one of ' if guess else 'role = "..."  # one of ')
        out += [f"[ecus.{identifier(node, taken)}]", role + " | ".join(ECU_ROLES),
                "sends = [" + ", ".join(map(toml_string, sends)) + "]",
                "receives = [" + ", ".join(map(toml_string, receives)) + "]", ""]
    return out


def _relative(path: Path, base: Path | None) -> str:
    """The DBC's path as the TOML names it: relative to the TOML's folder (the two move together)."""
    path = Path(path).resolve()
    if base is None:
        return str(path)
    rel = os.path.relpath(path, Path(base).resolve())
    return rel if not rel.startswith(os.path.join(os.pardir, os.pardir)) else str(path)  # beside, or absolute


ROLE_HINTS = (("ids", "ids"), ("actuat", "actuator"), ("control", "controller"), ("supervis", "supervisor"),
              ("sensor", "sensor"))  # a node's name -> the role it suggests (first match)


def guessed_role(node: str) -> str | None:
    """The ECU role a DBC node's name suggests (ROLE_HINTS), or None: what `idtool init` drafts."""
    lowered = node.lower()
    return next((role for hint, role in ROLE_HINTS if (lowered == hint if hint == "ids" else hint in lowered)), None)


TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def toml_string(text: str) -> str:
    """`text` as a TOML basic string that tomllib reads back as `text`: quotes, backslashes and
    every control character escaped. A lone surrogate (a file name that is not UTF-8) has no TOML
    form: ValueError, which the caller turns into a refusal naming the thing."""
    out = []
    for ch in str(text):
        if ch in TOML_ESCAPES:
            out.append(TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        elif 0xD800 <= ord(ch) <= 0xDFFF:
            raise ValueError(f"{text!r} is not valid Unicode (a name that is not UTF-8?)")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def comment(text: str) -> str:
    """Free text made safe on one line of a TOML comment: every control character (a newline would
    end the comment and start live TOML) and lone surrogate shown as '?'."""
    return "".join("?" if ord(ch) < 0x20 or ord(ch) == 0x7F or 0xD800 <= ord(ch) <= 0xDFFF else ch for ch in str(text))
