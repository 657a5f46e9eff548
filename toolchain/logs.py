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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .can_codec import EFF_FLAG, DecodeError, FrameRejected, SignalCodec, key_text
from .canlog import is_can_log, log_suffix, open_text, read_frames
from .errors import InputError
from .frameclock import GAP_SAMPLES, guard_us, interpolate_raws, interpolated, sampled_before, samples_of, to_us
from .system import SystemDescription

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

    def lost(self, names) -> np.ndarray | None:
        """Per sample, whether any of these signals was missing there (None: none ever was)."""
        if self.missing is None:
            return None
        names = [n for n in names if n in self.missing.columns]
        lost = self.missing[names].to_numpy(bool).any(axis=1) if names else np.zeros(len(self.missing), bool)
        return lost if lost.any() else None

    @property
    def signals(self) -> list[str]:
        return [c for c in self.samples.columns if c in self.system.signals]

    def frames_per_sample(self) -> pd.DataFrame:
        """How many frames of each signal arrived in each sample window (masquerade shows here)."""
        if self.frames is None:
            raise ValueError("a CSV log has no frame table")
        counts = {}
        keys = frame_keys(self.frames)
        codec = SignalCodec(self.system)
        for name in self.system.signals:
            ks = self.frames.loc[keys == codec.signal_key(name), "k"]
            counts[name] = ks.value_counts().reindex(self.samples.index, fill_value=0)
        return pd.DataFrame(counts, index=self.samples.index)


def read_log(path: str | Path, system: SystemDescription, require: list[str] | None = None,
             strict: bool = False, channel: str | None = None) -> SampledLog:
    """Load a log into sampled signals. `require` names the signals that must be present
    (default: every signal of the system); the system's other signals come along where the log
    has them. A CAN log's frames of ids the DBC does not describe are skipped and counted (a DBC
    of the monitored messages only is the normal case); `strict` refuses them instead. Bad input
    raises InputError naming file and place. Any log may come compressed (.gz, .bz2, .xz); a CAN
    log of several channels needs `channel`."""
    path = Path(path)
    required = list(system.signals) if require is None else list(require)
    for name in required:
        if name not in system.signals:
            raise InputError(system.path, f"unknown signal {name!r}", "signals")
    if log_suffix(path) == ".csv":
        return _read_csv(path, system, required)
    if is_can_log(path):
        frames = read_frames(path, channel)
        return frames_to_samples(frames, system, path, required, strict)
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
        raw = pd.read_csv(path, dtype=str, keep_default_na=False, skiprows=layout.skip_rows,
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


def samples_to_csv(log_or_table: SampledLog | pd.DataFrame, system: SystemDescription) -> bytes:
    """CSV bytes of a sample table, signal columns named as the system description maps them.

    Floats are written in their shortest round-trip form, so reading the file back gives the
    very same table."""
    table = log_or_table.samples if isinstance(log_or_table, SampledLog) else log_or_table
    renamed = table.rename(columns={n: s.column for n, s in system.signals.items()})
    buf = io.StringIO()
    renamed.to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue().encode("utf-8")


# --- CAN logs -----------------------------------------------------------------------------

def frames_to_samples(frames: pd.DataFrame, system: SystemDescription, source: str | Path,
                      require: list[str] | None = None, strict: bool = False) -> SampledLog:
    """Decode a frame table (t, can_id[, extended, fd], data[, place]) and align it to the sample
    grid; frames of ids the DBC does not describe are skipped and counted (strict: refused)."""
    source = Path(source)
    required = list(system.signals) if require is None else list(require)
    codec = SignalCodec(system)
    frames = frames.reset_index(drop=True)
    if "place" not in frames:
        frames["place"] = [f"frame {i + 1}" for i in range(len(frames))]
    _check_order(source, frames, system.sample_time)
    frames = frames.sort_values("t", kind="stable").reset_index(drop=True)
    keys = frame_keys(frames)
    skipped = dict(frames.attrs.get("skipped", {}))
    unknown = ~np.isin(keys, list(codec.known_keys))
    unknown_ids = [int(k) for k in np.unique(keys[unknown])]
    if unknown.any():
        if strict:
            i = int(np.argmax(unknown))
            raise InputError(source, f"frame id {key_text(int(keys[i]))} is not in {system.dbc_path.name} "
                                     "(without --strict such frames are skipped and counted)", frames["place"][i])
        skipped["unknown id"] = int(unknown.sum())
        frames, keys = frames[~unknown].reset_index(drop=True), keys[~unknown]
    frames["key"] = keys

    n_frames = len(frames)
    values = {n: np.full(n_frames, np.nan) for n in system.signals}
    fd = frames["fd"].tolist() if "fd" in frames else [False] * n_frames
    for i, (key, data) in enumerate(zip(keys.tolist(), frames["data"].tolist())):
        try:
            decoded = codec.decode(key, data, fd[i])
        except (FrameRejected, DecodeError, ValueError) as exc:
            raise InputError(source, f"frame {key_text(key)} with {len(data)} data bytes does not decode "
                                     f"per {system.dbc_path.name}: {exc}", frames["place"][i]) from None
        for name, value in decoded.items():
            values[name][i] = value
    for name, column in values.items():
        frames[name] = column

    period = system.sample_time
    anchor = system.roles.sample_anchor
    anchor_key = codec.signal_key(anchor)
    is_anchor = keys == anchor_key
    anchor_t = frames.loc[is_anchor, "t"].to_numpy()
    if anchor_t.size == 0:
        raise InputError(source, f"no {system.signals[anchor].message} frames (id {key_text(anchor_key)}), which "
                                 f"mark the samples of signal {anchor!r}")
    gaps = np.diff(anchor_t) > (GAP_SAMPLES + 1.5) * period
    if gaps.any():
        i = int(np.argmax(gaps))
        place = frames.loc[is_anchor, "place"].iloc[i + 1]
        raise InputError(source, f"no {anchor!r} frame for {anchor_t[i + 1] - anchor_t[i]:.6g} s before this one, more "
                                 f"than the {GAP_SAMPLES} missing samples a log may have: two recordings in one "
                                 "file? Split it there", place)
    t0 = float(anchor_t[0])
    period_us = int(round(period * 1e6))
    t_us = to_us(frames["t"].to_numpy())
    rows = {name: keys == codec.signal_key(name) for name in system.signals}
    starts, has_anchor, ks = samples_of({name: t_us[r] for name, r in rows.items()}, anchor, period_us,
                                        sampled_before(system))
    _check_missing(source, has_anchor, t0, period, anchor)
    k_all = np.full(len(frames), -1, np.int64)
    for name, r in rows.items():
        k_all[r] = ks[name]
    frames["k"] = k_all
    n_samples = len(starts)
    samples = pd.DataFrame(index=pd.RangeIndex(n_samples, name="k"))
    samples["t"] = np.round(samples.index.to_numpy() * period, 9)
    in_range = (k_all >= 0) & (k_all < n_samples)
    lost = {}
    resampled = interpolated(system)
    instants = starts + guard_us(period_us)
    for name in system.signals:
        sig_rows = frames[in_range & (keys == codec.signal_key(name))]
        if sig_rows.empty:
            continue
        if name in resampled:  # at the sample's instant, from the frames around it (frameclock)
            latest = pd.Series(resampled_at(codec, name, t_us[rows[name]], frames.loc[rows[name], name].to_numpy(),
                                            t_us[is_anchor][0], instants, period_us), index=samples.index)
        else:
            groups = sig_rows.groupby("k")[name]
            latest = groups.first() if system.platform.ids_sample == "first" else groups.last()
            latest = latest.reindex(samples.index)
        lost[name] = latest.isna().to_numpy()
        samples[name] = fill_missing(system, name, latest)
    missing = [n for n in required if n not in samples]
    if missing:
        sig = system.signals[missing[0]]
        raise InputError(source, f"no frames of signal {missing[0]!r} ({sig.message}, id "
                                 f"{key_text(codec.signal_key(missing[0]))})")
    present = [n for n in system.signals if n in samples]
    first_complete = int(samples[present].notna().all(axis=1).to_numpy().argmax())
    samples = samples.iloc[first_complete:]
    if samples[present].isna().any().any() or samples.empty:
        raise InputError(source, "no sample has a value for every signal")
    missing_frames = pd.DataFrame({n: lost[n] for n in present}, index=pd.RangeIndex(n_samples, name="k"))
    return SampledLog(source, system, samples[["t"] + present], frames, t0, skipped, unknown_ids,
                      missing_frames.iloc[first_complete:])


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
    if name in system.roles.plant_outputs or name in system.roles.context:
        values = values.interpolate(method="linear", limit_area="inside")
    return values.ffill()


def _check_order(source: Path, frames: pd.DataFrame, period: float) -> None:
    """A logger's buffers may write frames a little out of order (they are sorted); time that
    goes back by more than a period is a clock reset or a second recording, refused by place."""
    t = frames["t"].to_numpy(dtype=float)
    if t.size < 2:
        return
    back = t[1:] < np.maximum.accumulate(t)[:-1] - period
    if back.any():
        i = int(np.argmax(back)) + 1
        raise InputError(source, f"time goes back to {float(t[i])!r} s after {float(np.max(t[:i]))!r} s: a clock reset or "
                                 "a second recording in one file? Split it there", frames["place"].iloc[i])


def _check_missing(source: Path, has_anchor: np.ndarray, t0: float, period: float, anchor: str) -> None:
    """Missing samples are what lost frames look like (the IDS coasts through them), but an anchor
    missing from many of them is an anchor message of another period than the system's."""
    run, longest, at = 0, 0, 0
    for k, ok in enumerate(has_anchor.tolist()):
        run = 0 if ok else run + 1
        if run > longest:
            longest, at = run, k
    if longest > GAP_SAMPLES:
        raise InputError(source, f"no {anchor!r} frame in {longest} sample windows in a row up to t = "
                                 f"{t0 + at * period:.6f} s, more than the {GAP_SAMPLES} missing samples a log may "
                                 "have: two recordings in one file? Split it there")
    share = 1.0 - float(has_anchor.mean())
    if share > MAX_MISSING_SHARE:
        raise InputError(source, f"non-uniform sampling: no {anchor!r} frame in {share:.0%} of the {period:g} s "
                                 f"sample windows from t = {t0:.6f} s: is the system's sample time its message's "
                                 "period?")
