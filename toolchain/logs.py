"""One way in for logged data: a CSV or CAN log becomes a table of sampled signals.

:func:`read_log` is what every stage calls. A CAN log is decoded with the system's DBC and its
frames are aligned to the sample grid: sample k collects the frames in
[t0 + (k - guard) T, t0 + (k + 1 - guard) T), t0 being the first frame of the sample anchor
(the plant output), and takes each signal's latest value there. Every frame stays in a frame
table with its sample index, so duplicated (masqueraded) frames remain visible to later stages.
"""

from __future__ import annotations

import csv
import io
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .can_codec import CLASSIC_MAX_BYTES, EFF_FLAG, DecodeError, FrameRejected, SignalCodec, key_text
from .canlog import BLOCK_FRAMES, FrameBlock, FrameStream, is_can_log, log_suffix, open_text, payload_matrix
from .errors import InputError
from .frameclock import (
    GAP_SAMPLES,
    WindowClock,
    changed_after_anchor,
    first_in_window,
    guard_us,
    interpolate_raws,
    interpolated,
    max_span_us,
    sampled_before,
    taken_frames,
    to_us,
    unsure_after_anchor,
)
from .system import SystemDescription

__all__ = ["MAX_MISSING_SHARE", "TOLERANCE", "UNPLACED", "FrameSampling", "MissingFiller", "SampledLog",
           "StreamedLog", "crowded_samples", "fill_missing", "filled", "frame_keys", "frames_to_samples", "read_can_log",
           "read_log", "resampled_at", "samples_to_csv", "stream_can_log"]

TOLERANCE = 0.15  # fraction of a period a CSV's sampling may deviate from the grid
MAX_MISSING_SHARE = 0.25  # a CAN log whose anchor is missing from more samples has another period


def frame_keys(frames: pd.DataFrame) -> np.ndarray:
    """Each frame's key (can_codec.frame_key): the id, bit 31 set for a 29-bit one."""
    ids = frames["can_id"].to_numpy(dtype=np.int64)
    if "extended" not in frames:
        return ids
    return np.where(frames["extended"].to_numpy(dtype=bool), ids | EFF_FLAG, ids)


@dataclass
class SampledLog:
    """Sampled signals (column t plus one column per signal name) and, for CAN logs, every frame."""

    source: Path
    system: SystemDescription
    samples: pd.DataFrame
    frames: pd.DataFrame | None = None
    t0: float = 0.0  # absolute time of sample 0 in the source
    skipped: dict[str, int] = field(default_factory=dict)  # CAN logs: frames left out, by reason
    unknown_ids: list[int] = field(default_factory=list)  # ... the frame keys the DBC does not describe
    # CAN logs: per signal, True where a sample's window had no frame of it (a lost frame): its
    # value is held there, where the IDS takes it as missing and coasts (toolchain.frameclock)
    missing: pd.DataFrame | None = None
    mode: str | None = None  # "open" or "closed": the user's word on its loop mode (ident.mode decides otherwise)
    mode_why: str | None = None  # ... or ident.mode's decision, once made, and why
    # CAN logs: per sample (from sample 0 of the frame clock), how many frames of each signal came
    frame_counts: pd.DataFrame | None = None
    described_frames: int | None = None  # CAN logs: frames of the DBC's messages read
    # columns as read-only arrays, each taken from its table once: a campaign's detectors read
    # the same few columns of thousands of logs, and a pandas column access costs more than the
    # detector's arithmetic on it (the tables are complete when the log is made)
    _arrays: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def values(self, name: str) -> np.ndarray:
        """Column `name` of the samples as floats (read-only)."""
        return self._array(("samples", name), lambda: self.samples[name].to_numpy(float))

    def _array(self, key: tuple[str, str], make) -> np.ndarray:
        out = self._arrays.get(key)
        if out is None:
            out = np.asarray(make()).view()  # read-only through this view only, the table's own array untouched
            out.flags.writeable = False
            self._arrays[key] = out
        return out

    def lost(self, names) -> np.ndarray | None:
        """Per sample, whether any of these signals was missing there (None: none ever was)."""
        if self.missing is None:
            return None
        lost = np.zeros(len(self.missing), bool)
        for name in names:
            if name in self.missing.columns:
                lost |= self._array(("missing", name), lambda: self.missing[name].to_numpy(bool))
        return lost if lost.any() else None

    @property
    def signals(self) -> list[str]:
        """The system's signals the log has, in column order."""
        return [c for c in self.samples.columns if c in self.system.signals]

    def frames_per_sample(self) -> pd.DataFrame:
        """How many frames of each signal arrived in each sample window (masquerade shows here)."""
        if self.frame_counts is None:
            raise ValueError("a CSV log has no frames")
        return self.frame_counts.reindex(self.samples.index)


def read_log(path: str | Path, system: SystemDescription, require: list[str] | None = None,
             strict: bool = False, channel: str | None = None, keep_frames: bool = False) -> SampledLog:
    """Load a log into sampled signals. `require` names the signals that must be present
    (default: every signal of the system); the system's other signals come along where the log
    has them. A CAN log's frames of ids the DBC does not describe are skipped and counted (a DBC
    of the monitored messages only is the normal case); `strict` refuses them instead. Bad input
    raises InputError naming file and place. Any log may come compressed (.gz, .bz2, .xz); a CAN
    log of several channels needs `channel`. A CAN log is read in bounded memory beyond its samples
    and per-sample frame counts; `keep_frames` keeps its frame table too (every frame)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a directory, not a log file")
    required = list(system.signals) if require is None else list(require)
    for name in required:
        if name not in system.signals:
            raise InputError(system.path, f"unknown signal {name!r}", "signals")
    if log_suffix(path) == ".csv":
        return _read_csv(path, system, required)
    if is_can_log(path):
        return read_can_log(path, system, required, strict, channel, keep_frames)
    raise InputError(path, f"unknown log format {path.suffix or '(no suffix)'!r}: use .csv or a CAN log "
                           "(.log, .asc, .blf, .trc, .mf4)")


# --- CSV ----------------------------------------------------------------------------------

def _read_csv(path: Path, system: SystemDescription, required: list[str]) -> SampledLog:
    if not path.is_file():
        raise InputError(path, "no such file")
    layout = system.csv
    header_line = layout.skip_rows + 1  # 1-based line of the header (or of the first row, with names)
    first_line = header_line if layout.names else header_line + 1
    try:
        with open_text(path) as fh:  # decompressed and bounded (toolchain.bounded)
            raw = pd.read_csv(fh, dtype=str, keep_default_na=False, skiprows=layout.skip_rows,
                              header=None if layout.names else 0, names=list(layout.names) if layout.names else None,
                              skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise InputError(path, "empty file: no header and no rows") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a readable CSV: {exc}") from None
    if raw.empty:
        raise InputError(path, "no data rows after the header", f"line {first_line}")
    raw.columns = [str(c).strip() for c in raw.columns]
    columns = {layout.time_column: "t"} | {system.signals[n].column: n for n in required}
    for col, name in columns.items():
        if col not in raw.columns:
            what = "the time column" if name == "t" else f"signal {name!r}"
            raise InputError(path, f"missing column {col!r} for {what} (columns: {', '.join(raw.columns)})",
                             f"line {header_line}")
    present = {n for n in required} | {n for n, s in system.signals.items() if s.column in raw.columns}
    columns = {layout.time_column: "t"} | {system.signals[n].column: n for n in system.signals if n in present}
    _check_field_counts(path, len(raw.columns), first_line)
    table = pd.DataFrame(index=pd.RangeIndex(len(raw), name="k"))
    for col, name in columns.items():
        table[name] = _numeric_column(path, raw[col], col, first_line)
    _check_time(path, table["t"].to_numpy(), system.sample_time, first_line)
    for extra in raw.columns:
        if extra.startswith("true_"):
            numeric = pd.to_numeric(raw[extra], errors="coerce")
            table[extra] = numeric if numeric.notna().all() else raw[extra]
    return SampledLog(path, system, table, None, float(table["t"].iloc[0]))


def _check_field_counts(path: Path, expected: int, first_line: int) -> None:
    """pandas pads a row with too few fields silently; a truncated file must not pass."""
    with open_text(path) as fh:
        for line_no, row in enumerate(csv.reader(fh), start=1):
            if line_no >= first_line and row and len(row) != expected:
                raise InputError(path, f"row has {len(row)} fields where the header has {expected} "
                                       "(truncated file?)", f"line {line_no}")


def _numeric_column(path: Path, column: pd.Series, name: str, first_line: int) -> np.ndarray:
    values = pd.to_numeric(column.str.strip(), errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argmax(bad))
        cell = column.iloc[i]
        problem = "empty cell" if cell.strip() == "" else f"not a finite number: {cell!r}"
        raise InputError(path, f"column {name!r}: {problem}", f"line {i + first_line}")
    return values


def _check_time(path: Path, t: np.ndarray, period: float, first_line: int) -> None:
    steps = np.diff(t)
    if steps.size == 0:
        return
    for test, problem in ((steps == 0, "duplicated time"), (steps < 0, "time goes backwards")):
        if test.any():
            i = int(np.argmax(test))
            raise InputError(path, f"{problem}: t = {float(t[i + 1])!r} after t = {float(t[i])!r}", f"line {i + 1 + first_line}")
    off = np.abs(steps - period) > TOLERANCE * period
    if off.any():
        i = int(np.argmax(off))
        raise InputError(path, f"non-uniform sampling: step of {steps[i]:.6g} s where the system's sample "
                               f"time is {period:g} s (tolerance {TOLERANCE:.0%})", f"line {i + 1 + first_line}")


def samples_to_csv(log_or_table: SampledLog | pd.DataFrame, system: SystemDescription, header: bool = True) -> bytes:
    """CSV bytes of a sample table, signal columns named as the system description maps them
    (`header` False: the rows only, for a table written in pieces).

    Floats are written in their shortest round-trip form, so reading the file back gives the
    very same table."""
    table = log_or_table.samples if isinstance(log_or_table, SampledLog) else log_or_table
    renamed = table.rename(columns={n: s.column for n, s in system.signals.items()})
    buf = io.StringIO()
    renamed.to_csv(buf, index=False, lineterminator="\n", header=header)
    return buf.getvalue().encode("utf-8")


# --- CAN logs -----------------------------------------------------------------------------

def frames_to_samples(frames: pd.DataFrame, system: SystemDescription, source: str | Path,
                      require: list[str] | None = None, strict: bool = False) -> SampledLog:
    """Decode a frame table (t, can_id[, extended, fd], data[, place]) and align it to the sample
    grid; frames of ids the DBC does not describe are skipped and counted (strict: refused). The
    frame table stays in the SampledLog, with each frame's sample."""
    frames = frames.reset_index(drop=True)
    n = len(frames)
    keys = frame_keys(frames)
    if "place" in frames:
        units, numbers = zip(*(str(p).rsplit(" ", 1) for p in frames["place"])) if n else ((), ())
        unit, number = units[0] if n else "frame", np.array([int(x) for x in numbers], np.int64)
    else:
        unit, number = "frame", np.arange(1, n + 1, dtype=np.int64)
    payload, length = payload_matrix([bytes(d) for d in frames["data"]])
    block = FrameBlock(frames["t"].to_numpy(dtype=float), keys,
                       frames["fd"].to_numpy(dtype=bool) if "fd" in frames else np.zeros(n, bool),
                       payload, length, number, unit)
    sampling = FrameSampling(system, Path(source), strict, keep_frames=True)
    if n:
        sampling.feed(block)
    return sampling.finish(require, dict(frames.attrs.get("skipped", {})))


def read_can_log(path: str | Path, system: SystemDescription, require: list[str] | None = None,
                 strict: bool = False, channel: str | None = None, keep_frames: bool = False,
                 block_frames: int = BLOCK_FRAMES) -> SampledLog:
    """A CAN log's samples, read block by block (canlog.FrameStream): what it holds beyond the
    samples is bounded by a block, not by the log; `keep_frames` keeps the frame table too."""
    stream = FrameStream(path, channel, block_frames)
    sampling = FrameSampling(system, Path(path), strict, keep_frames)
    for block in stream:
        sampling.feed(block)
    return sampling.finish(require, dict(stream.skipped))


@dataclass
class StreamedLog:
    """What `stream_can_log` tells of a log whose samples it gave away: their count and columns,
    the frames of the DBC's messages read, how many frames of each signal its samples had (a
    masquerade shows there), the frames skipped."""

    samples: int
    signals: list[str]
    frames: int
    frames_per_sample: dict[str, np.ndarray]  # per signal: samples with 0, 1, 2, ... frames of it
    skipped: dict[str, int]
    unknown_ids: list[int]


def stream_can_log(path: str | Path, system: SystemDescription, write, require: list[str] | None = None,
                   strict: bool = False, channel: str | None = None,
                   block_frames: int = BLOCK_FRAMES) -> StreamedLog:
    """read_can_log for a log of any length: its samples (with t, missing values filled) go to
    `write` piece by piece, as DataFrames, and are held meanwhile in a temporary file, not in
    memory; memory is bounded by a block of frames whatever the log's length."""
    stream = FrameStream(path, channel, block_frames)
    sampling = FrameSampling(system, Path(path), strict, keep_frames=False, on_disk=True)
    for block in stream:
        sampling.feed(block)
    n, histogram, signals = 0, {}, None
    for samples, _, counts in sampling.chunks(require):
        write(samples)
        signals = [c for c in samples.columns if c != "t"]
        n += len(samples)
        for name in counts.columns:
            histogram[name] = _add_counts(histogram.get(name), np.bincount(counts[name].to_numpy()))
    return StreamedLog(n, signals or [], sampling.described_frames, histogram,
                       sampling.skipped(dict(stream.skipped)), sorted(sampling.unknown_ids))


def _add_counts(a: np.ndarray | None, b: np.ndarray) -> np.ndarray:
    if a is None:
        return b
    out = np.zeros(max(len(a), len(b)), np.int64)
    out[:len(a)] += a
    out[:len(b)] += b
    return out


def crowded_samples(histogram: dict[str, np.ndarray]) -> dict[str, tuple[int, int]]:
    """Per signal with samples of more frames than usual: (its usual frames per sample, the median
    over the log; the samples with more). A message faster than the sample time has several
    frames in every sample; a masquerade adds frames beyond them."""
    out = {}
    for name, hist in histogram.items():
        total = int(hist.sum())
        if total:
            usual = max(1, int(np.searchsorted(np.cumsum(hist), (total + 1) // 2)))
            extra = int(hist[usual + 1:].sum())
            if extra:
                out[name] = (usual, extra)
    return out


UNPLACED = -1  # a frame before the first anchor frame: the ECU cannot place it yet


class FrameSampling:
    """The frame clock over a stream of FrameBlocks (toolchain.frameclock), with bounded memory:
    frames are decoded per block (SignalCodec.decode_frames), held while a sample they may
    decide is open, and dropped once every sample they could touch is final. A sample is final
    when its window is closed (every frame before its end is known: a logger may write frames up
    to a period out of order, no more), and, for a resampled signal, when the frames up to its
    instant plus MAX_SPAN are known. The samples are the same whatever the blocks."""

    def __init__(self, system: SystemDescription, source: Path, strict: bool, keep_frames: bool,
                 on_disk: bool = False):
        self.system, self.source, self.strict = system, source, strict
        self.codec = SignalCodec(system)
        self.names = list(system.signals)
        self.key_of = {n: self.codec.signal_key(n) for n in self.names}
        self.known = np.array(sorted(self.codec.known_keys), np.int64)
        self.period = system.sample_time
        self.period_us = int(round(self.period * 1e6))
        self.anchor = system.roles.sample_anchor
        self.anchor_key = self.key_of[self.anchor]
        self.before = sampled_before(system)
        self.unsure = unsure_after_anchor(system)
        self.resampled = set(interpolated(system))
        self.first = system.platform.ids_sample == "first"
        s = len(self.names)
        self.buf = {"t": np.zeros(0), "us": np.zeros(0, np.int64), "key": np.zeros(0, np.int64),
                    "vals": np.zeros((0, s)), "number": np.zeros(0, np.int64), "fd": np.zeros(0, bool),
                    "payload": np.zeros((0, CLASSIC_MAX_BYTES), np.uint8), "length": np.zeros(0, np.int64),
                    "emitted": np.zeros(0, bool)}
        self.unit = "frame"
        self.running_max = -np.inf
        self.clock: WindowClock | None = None
        self.first_anchor_us = 0
        self.t0 = 0.0
        self.w_starts: list[int] = []  # closed windows from w_base on
        self.w_base = 0
        self.next_sample = 0
        self.checked_us = None  # anchors before this were checked for gaps
        self.last_anchor: float | None = None  # the last anchor frame checked for a gap
        self.run = 0
        self.has_total = 0
        self.skipped_unknown = 0
        self.described_frames = 0  # frames of the DBC's messages read
        self.unknown_ids: set[int] = set()
        self.spool = _Spool(on_disk)  # per final sample: values (NaN: missing), frame counts
        self.frames_of = {n: 0 for n in self.names}  # frames placed in a sample, per signal
        self.first_value: dict[str, int] = {}  # per signal, its first sample with a value
        self.keep_frames = keep_frames
        self.frame_rows: list[pd.DataFrame] = []

    # -- input --------------------------------------------------------------------------
    def feed(self, block: FrameBlock) -> None:
        """Takes the next block of frames (in log order) into the sampling."""
        self.unit = block.unit
        t = block.t
        before = np.maximum.accumulate(np.concatenate([[self.running_max], t]))[:-1]
        back = t < before - self.period
        if back.any():
            i = int(np.argmax(back))
            raise InputError(self.source, f"time goes back to {float(t[i])!r} s after {float(before[i])!r} s: a clock "
                                          "reset or a second recording in one file? Split it there", block.place(i))
        self.running_max = max(self.running_max, float(t.max()))
        known = np.isin(block.key, self.known)
        if not known.all():
            if self.strict:
                i = int(np.argmax(~known))
                raise InputError(self.source, f"frame id {key_text(int(block.key[i]))} is not in "
                                              f"{self.system.dbc_path.name} (without --strict such frames are "
                                              "skipped and counted)", block.place(i))
            self.skipped_unknown += int((~known).sum())
            self.unknown_ids.update(int(k) for k in np.unique(block.key[~known]))
        sel = np.flatnonzero(known)
        self.described_frames += len(sel)
        keys, fd, payload, length = block.key[sel], block.fd[sel], block.payload[sel], block.length[sel]
        vals = np.full((len(sel), len(self.names)), np.nan)
        failures = []
        for key in np.unique(keys).tolist():
            rows = np.flatnonzero(keys == key)
            try:
                decoded = self.codec.decode_frames(key, payload[rows], length[rows], fd[rows])
            except (FrameRejected, DecodeError, ValueError) as exc:
                failures.append((int(rows[getattr(exc, "index", 0)]), key, exc))
                continue
            for name, values in decoded.items():
                vals[rows, self.names.index(name)] = values
        if failures:
            i, key, exc = min(failures, key=lambda f: f[0])
            raise InputError(self.source, f"frame {key_text(key)} with {int(length[i])} data bytes does not decode "
                                          f"per {self.system.dbc_path.name}: {exc}", block.place(int(sel[i])))
        new = {"t": t[sel], "us": to_us(t[sel]), "key": keys, "vals": vals, "number": block.number[sel], "fd": fd,
               "payload": payload, "length": length, "emitted": np.zeros(len(sel), bool)}
        width = max(self.buf["payload"].shape[1], payload.shape[1])
        for part in (self.buf, new):
            if part["payload"].shape[1] < width:  # a CAN FD frame's 64 bytes beside classic frames' 8
                part["payload"] = np.pad(part["payload"], ((0, 0), (0, width - part["payload"].shape[1])))
        merged = {k: np.concatenate([self.buf[k], new[k]]) for k in self.buf}
        order = np.argsort(merged["t"], kind="stable")
        self.buf = {k: v[order] for k, v in merged.items()}
        self._step(final=False)

    # -- the frame clock -----------------------------------------------------------------
    def _place(self, number: int) -> str:
        return f"{self.unit} {int(number)}"

    def _step(self, final: bool) -> None:
        buf = self.buf
        horizon = None if final else int(round(self.running_max * 1e6)) - self.period_us - 1
        is_anchor = buf["key"] == self.anchor_key
        a_us = buf["us"][is_anchor]
        if self.clock is None:
            if a_us.size == 0 or horizon is not None and a_us[0] >= horizon:
                return
            self.first_anchor_us, self.t0 = int(a_us[0]), float(buf["t"][is_anchor][0])
            self.clock = WindowClock(self.first_anchor_us, self.period_us)
        self._check_gaps(buf["t"][is_anchor], a_us, buf["number"][is_anchor], horizon)
        starts, has, _ = self.clock.advance(a_us[a_us >= self.clock.start], horizon)
        self._count_missing(has)
        self.w_starts += starts
        if not self.w_starts:
            return
        n_closed = self.w_base + len(self.w_starts)
        w_starts = np.array(self.w_starts, np.int64)
        ends_last = self.clock.start
        k_last = n_closed
        if horizon is not None and self.resampled:  # a resampled value is known once MAX_SPAN after its instant is
            reach = w_starts + guard_us(self.period_us) + max_span_us(self.period_us)
            k_last = min(k_last, self.w_base + int(np.searchsorted(reach, horizon, side="left")))
        rows = {name: buf["key"] == self.key_of[name] for name in self.names}  # each signal's frames
        ks, anchor_first = self._assign(w_starts, ends_last, n_closed, final, rows)
        if k_last > self.next_sample:
            self._finalize(self.next_sample, k_last, ks, w_starts, rows, anchor_first)
            self.next_sample = k_last
        self._cut(ks, w_starts, final, rows)

    def _check_gaps(self, a_t, a_us, numbers, horizon) -> None:
        """Anchor frames further apart than GAP_SAMPLES missing samples: two recordings."""
        settled = np.ones(len(a_us), bool) if horizon is None else a_us < horizon
        if self.checked_us is not None:
            settled &= a_us >= self.checked_us
        t = a_t[settled]
        if t.size:
            chain = t if self.last_anchor is None else np.concatenate([[self.last_anchor], t])
            gaps = np.diff(chain) > (GAP_SAMPLES + 1.5) * self.period
            if gaps.any():
                i = int(np.argmax(gaps))
                raise InputError(self.source, f"no {self.anchor!r} frame for {chain[i + 1] - chain[i]:.6g} s before this "
                                              f"one, more than the {GAP_SAMPLES} missing samples a log may have: two "
                                              "recordings in one file? Split it there",
                                 self._place(numbers[settled][i + 1 - (len(chain) - len(t))]))
            self.last_anchor = float(t[-1])
        if horizon is not None:
            self.checked_us = horizon

    def _count_missing(self, has: list[bool]) -> None:
        """Missing samples are what lost frames look like (the IDS coasts through them); more than
        GAP_SAMPLES in a row are two recordings."""
        k = self.w_base + len(self.w_starts)
        held = np.flatnonzero(np.asarray(has, bool))
        self.has_total += len(held)
        if not held.size:
            self.run += len(has)
            return
        runs = np.diff(held, prepend=-1) - 1  # the missing samples before each held one
        runs[0] += self.run
        for at in np.flatnonzero(runs > GAP_SAMPLES)[:1].tolist():
            self.run = int(runs[at])
            self._end_run(k + int(held[at]))
        self.run = len(has) - 1 - int(held[-1])

    def _end_run(self, k: int) -> None:
        if self.run > GAP_SAMPLES:
            raise InputError(self.source, f"no {self.anchor!r} frame in {self.run} sample windows in a row up to t = "
                                          f"{self.t0 + (k - 1) * self.period:.6f} s, more than the {GAP_SAMPLES} "
                                          "missing samples a log may have: two recordings in one file? Split it there")
        self.run = 0

    def _assign(self, w_starts: np.ndarray, ends_last: int, n_closed: int, final: bool,
                rows: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Each buffered frame's sample, per signal (frameclock.assign over the closed windows):
        UNPLACED before the first anchor frame, n_closed after the last window at the log's end,
        and below the first held window for the frames kept from before it; and each closed
        window's first anchor frame (int64 max where none; None without unsure_after_anchor signals)."""
        us = self.buf["us"]
        k = np.full(len(us), np.iinfo(np.int64).min, np.int64)
        inside = us < ends_last
        k[inside] = np.searchsorted(w_starts, us[inside], side="right") - 1 + self.w_base
        if final:
            k[~inside] = n_closed
        ks = {name: k[r] for name, r in rows.items()}  # fancy indexing copies
        anchor_first = (first_in_window(us[rows[self.anchor]], ks[self.anchor] - self.w_base, len(w_starts))
                        if self.unsure else None)  # only changed_after_anchor reads it
        for name, reference in self.before.items():
            first = first_in_window(us[rows[reference]], ks[reference] - self.w_base, len(w_starts))
            k_name, t_name = ks[name], us[rows[name]]
            inside = (k_name >= self.w_base) & (k_name < n_closed)
            late = np.zeros(len(k_name), bool)
            late[inside] = t_name[inside] > first[k_name[inside] - self.w_base]
            k_name[late] += 1
        for name, r in rows.items():
            ks[name][us[r] < self.first_anchor_us] = UNPLACED
        return ks, anchor_first

    def _finalize(self, k0: int, k1: int, ks: dict[str, np.ndarray], w_starts: np.ndarray,
                  rows: dict[str, np.ndarray], anchor_first: np.ndarray | None) -> None:
        m = k1 - k0
        values = np.full((m, len(self.names)), np.nan)
        counts = np.zeros((m, len(self.names)), np.int32)
        instants = w_starts[k0 - self.w_base:k1 - self.w_base] + guard_us(self.period_us)
        for c, name in enumerate(self.names):
            k = ks[name]
            v = self.buf["vals"][rows[name], c]
            in_range = (k >= k0) & (k < k1)
            counts[:, c] = np.bincount(k[in_range] - k0, minlength=m)
            if name in self.resampled:
                if rows[name].any():
                    values[:, c] = resampled_at(self.codec, name, self.buf["us"][rows[name]], v, self.first_anchor_us,
                                                instants, self.period_us)
                continue
            if not in_range.any():
                continue
            kr, vr = k[in_range], v[in_range]
            pick = taken_frames(kr, self.first)
            values[kr[pick] - k0, c] = vr[pick]
        for name in self.unsure:  # a sampled_before value the controller may not have read: missing
            c = self.names.index(name)
            unsure = changed_after_anchor(self.buf["us"][rows[name]],
                                           self.codec.raw_of(name, self.buf["vals"][rows[name], c]),
                                           ks[name] - self.w_base, anchor_first)
            values[unsure[k0 - self.w_base:k1 - self.w_base], c] = np.nan
        for c, name in enumerate(self.names):
            self.frames_of[name] += int(counts[:, c].sum())
            if name not in self.first_value and not np.isnan(values[:, c]).all():
                self.first_value[name] = k0 + int(np.argmax(~np.isnan(values[:, c])))
        self.spool.write(values, counts)

    def _cut(self, ks: dict[str, np.ndarray], w_starts: np.ndarray, final: bool, rows: dict[str, np.ndarray]) -> None:
        """Drop the frames no open sample needs (the frame table takes them), keeping the window
        before the next sample (its frames may count for it) and, per id, the last frame before
        that (a resampled signal's frame before an instant)."""
        buf = self.buf
        if final:
            settled = np.ones(len(buf["us"]), bool)
            drop = settled
        else:
            keep_from = self.next_sample - 1
            if keep_from <= self.w_base:
                return
            settled = buf["us"] < int(w_starts[keep_from - self.w_base])  # their samples are final
            drop = settled.copy()
            for key in np.unique(buf["key"][settled]).tolist():
                drop[np.flatnonzero(settled & (buf["key"] == key))[-1]] = False
            self.w_starts = self.w_starts[keep_from - self.w_base:]
            self.w_base = keep_from
        fresh = np.flatnonzero(settled & ~buf["emitted"])
        self._emit(fresh, ks, rows)
        buf["emitted"][fresh] = True
        self.buf = {k: v[~drop] for k, v in buf.items()}

    def _emit(self, leaving: np.ndarray, ks: dict[str, np.ndarray], signal_rows: dict[str, np.ndarray]) -> None:
        """Frames leaving the buffer, into the frame table (each with its sample: the last of
        its signals', as a frame carries several)."""
        if not self.keep_frames or not len(leaving):
            return
        buf, rows = self.buf, leaving
        k = np.full(len(buf["us"]), UNPLACED, np.int64)
        for name, r in signal_rows.items():
            k[r] = ks[name]
        table = pd.DataFrame({"t": buf["t"][rows], "can_id": buf["key"][rows] & ~EFF_FLAG,
                              "extended": (buf["key"][rows] & EFF_FLAG) != 0, "fd": buf["fd"][rows],
                              "data": [buf["payload"][i, :n].tobytes() for i, n in zip(rows.tolist(),
                                                                                     buf["length"][rows].tolist())],
                              "place": [self._place(n) for n in buf["number"][rows].tolist()],
                              "key": buf["key"][rows]})
        for c, name in enumerate(self.names):
            table[name] = buf["vals"][rows, c]
        table["k"] = k[rows]
        self.frame_rows.append(table)

    # -- output -------------------------------------------------------------------------
    def _end(self, require: list[str] | None) -> tuple[list[str], int]:
        """The checks over the whole log once the last block is in: (the signals present, the
        first sample with a value of each)."""
        required = list(self.names) if require is None else list(require)
        if self.clock is None and not (self.buf["key"] == self.anchor_key).any():
            anchor = self.anchor
            raise InputError(self.source, f"no {self.system.signals[anchor].message} frames (id "
                                          f"{key_text(self.anchor_key)}), which mark the samples of signal {anchor!r}")
        self._step(final=True)
        n_samples = self.next_sample
        self._end_run(n_samples)
        share = 1.0 - self.has_total / max(n_samples, 1)
        if share > MAX_MISSING_SHARE:
            raise InputError(self.source, f"non-uniform sampling: no {self.anchor!r} frame in {share:.0%} of the "
                                          f"{self.period:g} s sample windows from t = {self.t0:.6f} s: is the system's "
                                          "sample time its message's period?")
        present = [n for n in self.names if self.frames_of[n]]
        absent = [n for n in required if n not in present]
        if absent:
            raise InputError(self.source, f"no frames of signal {absent[0]!r} ({self.system.signals[absent[0]].message}, "
                                          f"id {key_text(self.key_of[absent[0]])})")
        first = max((self.first_value.get(n, n_samples) for n in present), default=0)
        if first >= n_samples:
            raise InputError(self.source, "no sample has a value for every signal")
        return present, first

    def chunks(self, require: list[str] | None):
        """The samples once the last block is in, in pieces: (samples with t, missing marks,
        frame counts), from the first sample with every present signal on, missing values
        filled (fill_missing, piece by piece)."""
        present, first = self._end(require)
        columns = [self.names.index(n) for n in present]
        fillers = [MissingFiller(self.system, n) for n in present]
        queued = [[] for _ in present]  # filled values not yet given, per signal
        raw_queue: list[tuple[np.ndarray, np.ndarray]] = []  # (missing marks, counts) not yet given
        given = 0

        def ready(final: bool):
            nonlocal given
            filled = [np.concatenate(q) if q else np.zeros(0) for q in queued]
            marks = np.concatenate([m for m, _ in raw_queue]) if raw_queue else np.zeros((0, len(present)), bool)
            counts = np.concatenate([c for _, c in raw_queue]) if raw_queue else np.zeros((0, len(self.names)), np.int32)
            m = min([len(f) for f in filled] + [len(marks)])
            queued[:] = [[f[m:]] for f in filled]
            raw_queue[:] = [(marks[m:], counts[m:])] if len(marks) > m else []
            index = pd.RangeIndex(given, given + m, name="k")
            given += m
            keep = index >= first
            samples = pd.DataFrame(index=index)
            samples["t"] = np.round(index.to_numpy() * self.period, 9)
            for name, f in zip(present, filled):
                samples[name] = f[:m]
            lost = pd.DataFrame(marks[:m], index=index, columns=present)
            counted = pd.DataFrame(counts[:m], index=index, columns=self.names)
            return samples[keep], lost[keep], counted[keep]

        for values, counts in self.spool.read():
            for q, filler, c in zip(queued, fillers, columns):
                q.append(filler.push(values[:, c]))
            raw_queue.append((np.isnan(values[:, columns]), counts))
            yield ready(False)
        for q, filler in zip(queued, fillers):
            q.append(filler.close())
        yield ready(True)

    def finish(self, require: list[str] | None, skipped: dict[str, int]) -> SampledLog:
        """The SampledLog, once the last block is in."""
        pieces = list(self.chunks(require))
        samples, lost, counts = (pd.concat([p[i] for p in pieces]) for i in range(3))
        index = pd.RangeIndex(int(samples.index[0]), int(samples.index[0]) + len(samples), name="k")
        samples.index = lost.index = counts.index = index
        frames = pd.concat(self.frame_rows, ignore_index=True) if self.keep_frames and self.frame_rows else None
        return SampledLog(self.source, self.system, samples, frames, self.t0, self.skipped(skipped),
                          sorted(self.unknown_ids), lost, frame_counts=counts, described_frames=self.described_frames)

    def skipped(self, skipped: dict[str, int]) -> dict[str, int]:
        """The frames left out, by reason: the stream's, and those of ids the DBC does not describe."""
        return dict(skipped) | ({"unknown id": self.skipped_unknown} if self.skipped_unknown else {})


class _Spool:
    """The reader's final samples until the log's end decides their columns and first row: in
    memory, or (`on_disk`) in a temporary file, so that a long log's samples need no memory."""

    def __init__(self, on_disk: bool):
        self.file = tempfile.TemporaryFile(prefix="idtool-samples-") if on_disk else None
        self.pieces: list[tuple[np.ndarray, np.ndarray]] = []

    def write(self, values: np.ndarray, counts: np.ndarray) -> None:
        if self.file is None:
            self.pieces.append((values, counts))
        else:
            np.save(self.file, values)
            np.save(self.file, counts)

    def read(self):
        if self.file is None:
            yield from self.pieces
            return
        end = self.file.tell()
        self.file.seek(0)
        while self.file.tell() < end:
            yield np.load(self.file), np.load(self.file)
        self.file.close()


def resampled_at(codec: SignalCodec, name: str, t_us: np.ndarray, values: np.ndarray, first_anchor_us: int,
                 instants: np.ndarray, period_us: int) -> np.ndarray:
    """A resampled signal's value at each sample instant (frameclock.interpolate_raws on its raw
    field, from its time-sorted frames; those before the first anchor frame the ECU cannot place),
    NaN where unknown."""
    placed = np.asarray(t_us) >= first_anchor_us
    raw, known = interpolate_raws(np.asarray(t_us)[placed], codec.raw_of(name, np.asarray(values)[placed]),
                                  instants, period_us)
    return np.where(known, codec.value_of(name, raw), np.nan)


def fill_missing(system: SystemDescription, name: str, values: pd.Series) -> pd.Series:
    """A signal's samples with its missing values (NaN: a lost frame) filled for the batch stages,
    which need a value at every sample: a measured signal (plant output, context) linearly between
    its neighbours, as near the plant's value as a sample can be told offline; a command or a
    setpoint held, as the ECUs that lost the frame hold it. Leading gaps stay NaN (the sample is
    dropped); the IDS itself coasts through every missing value (SampledLog.missing marks them)."""
    return pd.Series(filled(system, name, values.to_numpy(dtype=float)), index=values.index, name=values.name)


def filled(system: SystemDescription, name: str, values: np.ndarray) -> np.ndarray:
    """fill_missing over an array."""
    filler = MissingFiller(system, name)
    return np.concatenate([filler.push(values), filler.close()])


class MissingFiller:
    """fill_missing over a signal's samples given piece by piece (the reader's blocks): `push`
    returns the filled values that are final so far, in order; a measured value after the last
    known one waits for the next known one (or `close`, which holds the last). The values are
    those of one piece, bit for bit: each missing one interpolated from its two known neighbours
    by the same np.interp pandas' linear interpolation uses, on positions whose differences are
    the same integers."""

    def __init__(self, system: SystemDescription, name: str):
        self.measured = name in system.roles.plant_outputs or name in system.roles.context
        self.seen = 0  # samples pushed
        self.last: tuple[int, float] | None = None  # the last known value and its sample
        self.waiting = 0  # samples after it, not yet returned

    def push(self, values: np.ndarray) -> np.ndarray:
        """The next values with the missing ones filled as the ECU holds them; a value still unknown waits for the next push."""
        values = np.asarray(values, dtype=float)
        start, self.seen = self.seen, self.seen + len(values)
        known = np.flatnonzero(~np.isnan(values))
        if not self.measured:  # held
            out = values.copy()
            if self.last is not None:
                out[:known[0] if known.size else len(out)] = self.last[1]
            if known.size:
                out[known[0]:] = pd.Series(out[known[0]:]).ffill().to_numpy()
                self.last = (start + int(known[-1]), float(values[known[-1]]))
            return out
        if not known.size:
            if self.last is None:
                return values.copy()  # leading: stays missing
            self.waiting += len(values)
            return np.zeros(0)
        pos = start + known  # every sample from the first waiting one to the last known one is final now
        first = start - self.waiting
        out = np.full(int(pos[-1]) - first + 1, np.nan)
        xp, fp = pos, values[known]
        if self.last is not None:
            xp, fp = np.concatenate([[self.last[0]], pos]), np.concatenate([[self.last[1]], fp])
            lo = first
        else:
            lo = int(pos[0])  # before the first known value: stays missing
        x = np.arange(lo, int(pos[-1]) + 1)
        out[lo - first:] = np.interp(x.astype(float), xp.astype(float), fp)
        out[pos - first] = values[known]
        self.last, self.waiting = (int(pos[-1]), float(values[known[-1]])), len(values) - 1 - int(known[-1])
        return out

    def close(self) -> np.ndarray:
        """The values still waiting at the end: the last known one held."""
        out = np.full(self.waiting, self.last[1] if self.last is not None else np.nan)
        self.waiting = 0
        return out

