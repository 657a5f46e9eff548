"""Frame timing as evidence: the timing residuals, in one definition.

The value residuals judge what frames say; an attacker who plays the network changes when and how
often they come. For every monitored message (each CAN id that carries a system signal) the IDS
tracks its sender's clock, frame by frame, in the same uint32 microseconds as the frame clock
(toolchain.frameclock), and raises three kinds of timing alarm:

- ``extra``: a frame sooner than ``min_gap_us`` after the message's last accepted frame: an
  injected or fabricated frame, a second sender on the id, a duplicate. The flagged frame is not
  accepted (the genuine sender's clock is not pulled by it). A frame inserted between two genuine
  ones alarms wherever it lies: near its sender's instant the genuine frame after it is extra,
  away from it the inserted frame is off its sender's clock (``phase``), or extra itself. Only a
  sender whose phase is not judged relies on ``min_gap_us`` alone, which then needs to lie above
  half a period.
- ``missing``: no frame for longer than ``max_gap_us`` (suppressed frames, a sender driven
  bus-off, a flood that starves the id). It is judged when a sample's window closes (silence the
  IDS already knows of) and when the next frame comes, once per silence.
- ``phase``: a frame further than ``max_dev_us`` from its sender's tracked instant (a
  masquerader's own clock after a take-over, a sender restarted). The instant follows the sender
  as the frame clock follows the anchor's: a first-order loop, corrected by 1/2^PHASE_SHIFT of
  each accepted frame's deviation, that steps whole periods over lost frames; a frame off its
  instant moves it to that frame at once (two senders on an id then alarm at every frame of
  either, and the genuine one alone again, once).
- ``rate``: a step in the sender's clock rate (its skew against the IDS's clock) between two
  blocks of RATE_PERIODS periods: another ECU's crystal sending on the id at the genuine phase,
  which the phase loop follows (Cho and Shin's clock-skew fingerprinting, USENIX Security 2016).
  Each block's rate is the slope between the earliest frames of its first and last quarters, in
  integers (`block_rate`), judged against each of the RATE_LAGS blocks before it; the first
  block of a sender only sets its reference.

The thresholds are calibrated per message from nominal frame logs (toolchain.calibrate.timing)
and written to calibration.json; ``TimingMonitor`` is the reference the generated C
(ids_on_frame) reproduces bit for bit. The trackers survive a restart of the IDS (a gap or a
forward time jump: silence is what the ``missing`` alarm is for) and start afresh only when the
clock goes back (logs joined out of order: no gap can be measured across it).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BUS_ERRORS_BIT", "EXTRA", "KINDS", "MAX_MESSAGES", "MISSING", "PHASE", "PHASE_SHIFT", "RATE", "RATE_BITS",
           "RATE_LAGS", "RATE_MAX_DEV_US", "RATE_PERIODS", "MessageTiming", "TimingCalibration", "TimingMonitor", "block_rate",
           "flag_bit", "flag_names", "max_bus_errors_of", "message_bits", "messages_of", "narrowed_pair", "phase_correction",
           "rate_ppm", "sender_roles"]

EXTRA, MISSING, PHASE, RATE = 0, 1, 2, 3  # a message's kinds: bit 4 * message + kind of the flags word
KINDS = ("extra", "missing", "phase", "rate")
PHASE_SHIFT = 4  # a sender's tracked instant moves by 1/16 of each accepted frame's deviation
MAX_MESSAGES = 10  # 4 kinds each in the C's uint64 flags word
BUS_ERRORS_BIT = 1 << (len(KINDS) * MAX_MESSAGES)  # more error frames in a sample's window than the nominal bus shows
# A sender's rate is judged per block of this many of its periods: the slope's noise falls as the
# block's length to the power 1.5 (0.7 ms of jitter at a 50 ms period: about 7 ppm over 256
# periods), and a block must be short enough that a take-over is seen while the attack lasts.
RATE_PERIODS = 256
# Each block's rate is judged against the two blocks before it: a take-over inside a block splits
# the step between that block and the next, but the block after it against the one before it
# holds the whole step.
RATE_LAGS = 2
RATE_BITS = 8  # a block's rate: microseconds per period, in 1/2^RATE_BITS (int32 all through)
RATE_MAX_DEV_US = 1 << 20  # a frame further than this off its block's grid starts a new block (the rate fits int32)


def flag_bit(message: int, kind: int) -> int:
    """The bit of (message, kind) in a timing flags word."""
    return 1 << (len(KINDS) * message + kind)


def message_bits(message: int) -> int:
    """Every kind's bit of one message in a timing flags word."""
    return ((1 << len(KINDS)) - 1) << (len(KINDS) * message)


def rate_ppm(rate_q: int, period_us: int) -> float:
    """A rate in 1/2^RATE_BITS microseconds per period, as parts per million of the period."""
    return rate_q / (1 << RATE_BITS) / period_us * 1e6


def _truncated_div(a: int, b: int) -> int:
    """a / b truncated toward zero (C's integer division), b > 0."""
    return a // b if a >= 0 else -((-a) // b)


def block_rate(early: tuple[int, int], late: tuple[int, int]) -> int:
    """A block's rate from the earliest frame (period index, deviation from the block's grid in
    microseconds) of its first and of its last quarter: microseconds per period in
    1/2^RATE_BITS, truncated toward zero. Queueing, arbitration and the sender's task only delay
    a frame, so the earliest frames lie on the sender's own clock: a collision with another
    sender's frames, which the least-squares slope takes for a rate (tens of ppm over a block
    where two clocks beat), does not move them. int32 all through, as the C."""
    return _truncated_div((late[1] - early[1]) << RATE_BITS, late[0] - early[0])


def phase_correction(dev_us: int) -> int:
    """dev / 2^PHASE_SHIFT, truncated toward zero (as C's integer division)."""
    return _truncated_div(dev_us, 1 << PHASE_SHIFT)


def sender_roles(system, messages: list["MessageTiming"]) -> list[str]:
    """Each monitored message's timing-alarm target: the role of the ECU that sends it (its first
    signal's sender; the signal's own name where no ECU is declared to send it)."""
    senders = {name: ecu.role for ecu in system.ecus.values() for name in ecu.sends}
    return [senders.get(m.signals[0], m.signals[0]) for m in messages]


def narrowed_pair(pairs: list, timed: set[str]) -> int | None:
    """The pair of a localization row that frame timing points to: a row that several (target,
    class) pairs share is narrowed to its one external pair whose target raised a timing alarm
    within the pattern's window (``timed``: those targets). None: the row stands as it is (one
    pair, or no external pair timed, or more than one). The generated C applies the same rule
    (ids_stepped, from codegen's per-row message masks)."""
    if len(pairs) < 2:
        return None
    hits = [q for q, (target, klass) in enumerate(pairs) if klass == "external" and target in timed]
    return hits[0] if len(hits) == 1 else None


def _signed(us: int) -> int:
    us &= 0xFFFFFFFF
    return us - 0x100000000 if us >= 0x80000000 else us


@dataclass(frozen=True)
class MessageTiming:
    """One monitored message's calibrated timing: its key (the id, bit 31 for a 29-bit one), the
    signals it carries, its sender's period in the IDS's clock and the thresholds
    (``max_dev_us`` 0: an aperiodic sender, its phase is not judged; ``max_rate_step`` 0: its
    rate is not judged, else in 1/2^RATE_BITS microseconds per period)."""

    key: int
    signals: tuple[str, ...]
    period_us: int
    min_gap_us: int
    max_gap_us: int
    max_dev_us: int
    max_rate_step: int = 0

    def to_json(self) -> dict:
        """The message's entry in calibration.json's ``timing.messages``."""
        return {"key": self.key, "signals": list(self.signals), "period_us": self.period_us,
                "min_gap_us": self.min_gap_us, "max_gap_us": self.max_gap_us, "max_dev_us": self.max_dev_us,
                "max_rate_step": self.max_rate_step}

    @classmethod
    def from_json(cls, d: dict) -> "MessageTiming":
        """An entry written by to_json (schema.check_timing has checked it); one written before
        rates were judged has none."""
        return cls(int(d["key"]), tuple(d["signals"]), int(d["period_us"]), int(d["min_gap_us"]),
                   int(d["max_gap_us"]), int(d["max_dev_us"]), int(d.get("max_rate_step", 0)))


def messages_of(calibration: dict) -> list[MessageTiming]:
    """The monitored messages of a calibration.json (read and checked: schema.check_timing); none
    where it has no timing residuals."""
    return [MessageTiming.from_json(m) for m in calibration.get("timing", {}).get("messages", [])]


def max_bus_errors_of(calibration: dict) -> int | None:
    """The error frames a sample's window may hold in a calibration.json (None: not judged)."""
    return calibration.get("timing", {}).get("bus_errors", {}).get("max_per_sample")


def flag_names(messages: list[MessageTiming], flags: int) -> list[str]:
    """A flags word as residual names: ``timing:<first signal>:<kind>``, and ``timing:bus:errors``."""
    return [f"timing:{m.signals[0]}:{KINDS[k]}" for j, m in enumerate(messages) for k in range(len(KINDS))
            if flags & flag_bit(j, k)] + (["timing:bus:errors"] if flags & BUS_ERRORS_BIT else [])


class _Tracker:
    __slots__ = ("frames", "last_us", "expected_us", "silent", "dev_us", "block_us", "slot", "n", "early", "late",
                 "refs", "blocks", "rate_steps")

    def __init__(self):
        self.frames = 0  # accepted frames (0, 1, or 2 meaning "2 or more")
        self.last_us = 0  # the last accepted frame
        self.expected_us = 0  # the sender's next instant
        self.silent = False  # a `missing` alarm raised for the silence since last_us
        self.dev_us = 0  # the last accepted frame's deviation from its instant (what max_dev_us judges)
        self.refs: tuple[int, ...] = ()  # the last RATE_LAGS whole blocks' rates (block_rate), the latest first
        self.blocks = 0  # blocks closed, and of the last one (what calibrate reads) ...
        self.rate_steps: tuple[int, ...] = ()  # ... its rate's steps from each of them
        self.open_block(0)

    def open_block(self, t_us: int) -> None:
        """A rate block starting at this accepted frame (period index 0 of its grid)."""
        self.block_us, self.slot, self.n = t_us, 0, 1
        self.early, self.late = (0, 0), None  # the earliest frame of the first and the last quarter: (index, deviation)

    def add(self, slot: int, d: int) -> None:
        """An accepted frame at period index `slot` of the block, `d` us off its grid."""
        self.slot, self.n = slot, self.n + 1
        if slot < RATE_PERIODS // 4:
            if d < self.early[1]:
                self.early = (slot, d)
        elif slot >= RATE_PERIODS - RATE_PERIODS // 4 and (self.late is None or d < self.late[1]):
            self.late = (slot, d)

    def close_block(self) -> int | None:
        """The block's rate joins the references: its largest step from those before (None: none)."""
        rate = block_rate(self.early, self.late)
        self.rate_steps = tuple(abs(rate - r) for r in self.refs)
        self.refs, self.blocks = (rate, *self.refs)[:RATE_LAGS], self.blocks + 1
        return max(self.rate_steps) if self.rate_steps else None


class TimingMonitor:
    """The timing residuals of a system's monitored messages, fed frame by frame in uint32
    microseconds; each call returns the flags word it raises (flag_bit). With `max_bus_errors`,
    error frames are judged too: more of them in one sample's window raise BUS_ERRORS_BIT (a
    bus-off attack drives its victim off the bus with a burst of them)."""

    def __init__(self, messages: list[MessageTiming], max_bus_errors: int | None = None):
        self.messages = list(messages)
        self.max_bus_errors = max_bus_errors
        self.index = {m.key: j for j, m in enumerate(self.messages)}
        self.trackers = [_Tracker() for _ in self.messages]
        self.bus_errors = 0  # error frames in the open window (255 at most, the C's uint8)

    def reset(self) -> None:
        """Every tracker afresh: the clock went back."""
        self.trackers = [_Tracker() for _ in self.messages]
        self.bus_errors = 0

    def on_error(self) -> int:
        """An error frame: BUS_ERRORS_BIT when it is the first beyond the window's allowance."""
        if self.max_bus_errors is None:
            return 0
        self.bus_errors = min(self.bus_errors + 1, 255)
        return BUS_ERRORS_BIT if self.bus_errors == self.max_bus_errors + 1 else 0

    def on_frame(self, key: int, t_us: int) -> int:
        """A decoded frame of `key` at t_us (modulo 2^32): the flags it raises."""
        j = self.index.get(key)
        if j is None:
            return 0
        m, tr = self.messages[j], self.trackers[j]
        t_us &= 0xFFFFFFFF
        gap = (t_us - tr.last_us) & 0xFFFFFFFF
        if tr.frames == 0 or gap >= 0x80000000:  # the first frame, or before the last accepted one: the clock went back
            tr.frames, tr.last_us, tr.expected_us, tr.silent = 1, t_us, (t_us + m.period_us) & 0xFFFFFFFF, False
            tr.refs = ()
            tr.open_block(t_us)
            return 0
        if gap < m.min_gap_us:
            return flag_bit(j, EXTRA)  # not accepted: the genuine sender's clock stays its own
        flags = flag_bit(j, MISSING) if gap > m.max_gap_us and not tr.silent else 0
        dev = _signed(t_us - tr.expected_us)
        half = m.period_us // 2
        slots = 1
        if dev > half:  # frames lost since: the instant steps whole periods
            periods = (dev + half) // m.period_us
            tr.expected_us = (tr.expected_us + periods * m.period_us) & 0xFFFFFFFF
            dev -= periods * m.period_us
            slots += periods
        tr.dev_us = dev
        off = bool(m.max_dev_us) and abs(dev) > m.max_dev_us
        if off:
            flags |= flag_bit(j, PHASE)
        # off its instant (or half a period early, whatever is judged) the tracker locks onto the
        # frame at once: a sender back after a take-over alarms once, not for as long as a 1/16
        # correction takes to reach it
        relock = off or dev < -half
        tr.expected_us = (tr.expected_us + m.period_us + (dev if relock else phase_correction(dev))) & 0xFFFFFFFF
        tr.frames, tr.last_us, tr.silent = 2, t_us, False
        return flags | self._rate(j, m, tr, t_us, slots, relock)

    @staticmethod
    def _rate(j: int, m: MessageTiming, tr: _Tracker, t_us: int, slots: int, relock: bool) -> int:
        """An accepted frame `slots` periods after the one before, into its sender's rate block:
        the RATE flag when it closes a block whose rate steps beyond max_rate_step from the
        block's before. A relock (the sender's phase jumped), a frame far off the block's grid
        or a block stretched by a long silence opens a new block; the reference stays."""
        slot = tr.slot + slots
        d = _signed(t_us - tr.block_us - slot * m.period_us) if slot <= 2 * RATE_PERIODS else RATE_MAX_DEV_US
        if relock or abs(d) >= RATE_MAX_DEV_US:
            tr.open_block(t_us)
            return 0
        tr.add(slot, d)
        if slot < RATE_PERIODS:
            return 0
        step = tr.close_block() if 2 * tr.n >= RATE_PERIODS else None  # a block mostly lost says nothing
        tr.open_block(t_us)
        return flag_bit(j, RATE) if step is not None and m.max_rate_step and step > m.max_rate_step else 0

    def at(self, now_us: int) -> int:
        """The silences longer than their max_gap_us at now_us (a sample's window closing), each
        raised once; the window's error frames are counted afresh after it."""
        flags, self.bus_errors = 0, 0
        for j, (m, tr) in enumerate(zip(self.messages, self.trackers)):
            if tr.frames and not tr.silent:
                since = (now_us - tr.last_us) & 0xFFFFFFFF
                if m.max_gap_us < since < 0x80000000:
                    tr.silent = True
                    flags |= flag_bit(j, MISSING)
        return flags


class TimingCalibration:
    """The calibrated messages (toolchain.timing.MessageTiming) with the evidence behind each
    threshold; ``to_json`` is calibration.json's ``timing``."""

    def __init__(self, messages: list[MessageTiming], evidence: list[dict], source: list[str], pfa: float,
                 bus_errors: dict | None = None):
        self.messages, self.evidence, self.source, self.pfa = messages, evidence, source, pfa
        self.bus_errors = bus_errors  # {"max_per_sample", "evidence"}, or None: error frames not judged

    def to_json(self) -> dict:
        """calibration.json's ``timing``: per message its thresholds and their evidence."""
        return {"source": self.source,
                "form": ("per message: extra = a frame sooner than min_gap_us after the last accepted one; missing = "
                         "no frame for longer than max_gap_us; phase = a frame further than max_dev_us from its "
                         "sender's tracked instant (0: not judged); rate = a step beyond max_rate_step "
                         f"(1/2^{RATE_BITS} us per period; 0: not judged) between the clock rate of a block of "
                         f"{RATE_PERIODS} periods and each of the {RATE_LAGS} blocks before it; bus errors = more "
                         "error frames in a sample's window than max_per_sample; toolchain/timing.py"),
                "messages": [m.to_json() | {"evidence": e} for m, e in zip(self.messages, self.evidence)],
                **({"bus_errors": self.bus_errors} if self.bus_errors is not None else {})}

    @classmethod
    def from_json(cls, timing: dict, pfa: float) -> "TimingCalibration":
        """calibration.json's ``timing`` (schema.check_timing has checked it), for `idtool check`."""
        return cls([MessageTiming.from_json(m) for m in timing["messages"]], [m.get("evidence", {}) for m in timing["messages"]],
                   list(timing.get("source", [])), pfa, timing.get("bus_errors"))

    def lines(self) -> list[str]:
        """What calibrate prints of it, and `idtool check`."""
        out = [f"timing residuals, from {len(self.source)} frame log(s):"]
        for m, e in zip(self.messages, self.evidence):
            phase = f"phase > {m.max_dev_us} us" if m.max_dev_us else "phase not judged (aperiodic)"
            if m.max_rate_step:
                phase += (f", rate step > {rate_ppm(m.max_rate_step, m.period_us):.0f} ppm (seen within "
                          f"{RATE_LAGS * RATE_PERIODS + RATE_PERIODS // 4} frames of a take-over)")
            out.append(f"  {m.signals[0]} (0x{m.key & 0x1FFFFFFF:X}, period {m.period_us} us): extra < {m.min_gap_us} us, "
                       f"missing > {m.max_gap_us} us ({e.get('missing_frames_alarmed', '?')} frames in a row), {phase}; "
                       f"{e.get('frames', 0)} nominal frames, {e.get('alarms', 0)} alarms, "
                       f"rate <= {e.get('pfa_upper_95', 1.0):.2g} at 95 %")
            out += [f"    weak: {w}" for w in e.get("weak", [])]
        if self.bus_errors is not None:
            e = self.bus_errors.get("evidence", {})
            out.append(f"  error frames: more than {self.bus_errors['max_per_sample']} in a sample's window alarm; "
                       f"{e.get('error_frames', '?')} in {e.get('windows', '?')} nominal windows "
                       f"(at most {e.get('most_in_a_window', '?')} in one)")
        return out
