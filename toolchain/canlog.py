"""Raw CAN logs: every frame as it appeared on the bus, read and written through python-can.

Reading gives a frame table (t in s, can_id, extended, fd, data); decoding and sampling are done by
:mod:`toolchain.logs`. Formats by suffix: candump ``-L`` ``.log`` (plain and ``-t`` candump text
too, through cantools' log parser), Vector ``.asc``, ``.blf``, PCAN ``.trc``, ASAM ``.mf4``.
Writing: ``.log`` and ``.asc``, with no wall-clock time in them so that a run is reproducible.
"""

from __future__ import annotations

import bz2
import datetime as dt
import gzip
import io
import lzma
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterable

import can
import cantools
import numpy as np
import pandas as pd

from .errors import InputError

READ_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".mf4", ".txt")
WRITE_SUFFIXES = (".log", ".asc")
COMPRESSED = {".gz": gzip.open, ".bz2": bz2.open, ".xz": lzma.open}  # any format may come compressed


def log_suffix(path: str | Path) -> str:
    """A log's format suffix: its own, or the one before a compression suffix (.asc.gz: .asc)."""
    p = Path(path)
    if p.suffix.lower() in COMPRESSED:
        p = p.with_suffix("")
    return p.suffix.lower()


def open_text(path: str | Path):
    """A log's text, decompressed where its suffix says so."""
    opener = COMPRESSED.get(Path(path).suffix.lower(), open)
    return opener(path, "rt", newline="", encoding="utf-8", errors="replace")


def is_can_log(path: str | Path) -> bool:
    return log_suffix(path) in READ_SUFFIXES


# --- reading ------------------------------------------------------------------------------

FRAME_COLUMNS = ["t", "can_id", "extended", "fd", "data", "place", "channel"]
TIME_LIMIT = 1e10  # s: a timestamp beyond this (the year 2286 in epoch seconds) is no logger's
CAN_ERR_FLAG, CAN_RTR_FLAG = 0x20000000, 0x40000000  # candump writes an error frame's id with this flag
# candump -L: "(1436509052.249713) can0 110#0000", "... 12345678#R", "... 110##1AABB" (CAN FD), "... 110#00 R"
CANDUMP_L = re.compile(r"\((?P<t>[^)]*)\)\s+(?P<channel>\S+)\s+(?P<id>[0-9A-Fa-f]+)#(?P<rest>\S*)(?:\s+[RT])?\s*$")


def read_frames(path: str | Path, channel: str | None = None) -> pd.DataFrame:
    """Frame table of a CAN log: columns t (s), can_id (without flags), extended, fd, data
    (bytes), place (for messages), channel. Error and remote frames are left out and counted in
    attrs["skipped"]; a timestamp that is not finite or beyond TIME_LIMIT is refused by place. A
    compressed log (.gz, .bz2, .xz after the format's suffix) is read as its content. A log of
    several channels needs `channel`; the frames of the others are left out and counted."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a directory, not a log file")
    if not path.is_file():
        raise InputError(path, "no such file")
    suffix = log_suffix(path)
    if suffix not in READ_SUFFIXES:
        raise InputError(path, f"unknown log format {suffix or '(no suffix)'!r} (CAN logs: {', '.join(READ_SUFFIXES)}, "
                               f"each optionally {', '.join(COMPRESSED)}; or .csv)")
    opener = COMPRESSED.get(path.suffix.lower())
    if opener is None:
        table = _read_plain(path, suffix)
    else:
        with tempfile.TemporaryDirectory(prefix="idtool-log-") as tmp:
            plain = Path(tmp) / f"log{suffix}"
            try:
                with opener(path, "rb") as src, open(plain, "wb") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)
            except (OSError, EOFError, lzma.LZMAError) as exc:
                raise InputError(path, f"cannot decompress: {exc}") from None
            try:
                table = _read_plain(plain, suffix)
            except InputError as exc:  # the decompressed copy's refusal, named by the file the user gave
                raise InputError(path, exc.problem, exc.place) from None
    return _select_channel(path, table, channel)


def _read_plain(path: Path, suffix: str) -> pd.DataFrame:
    skipped = {"error frames": 0, "remote frames": 0}
    if suffix == ".txt":
        rows = _read_candump_text(path, skipped)
    elif suffix == ".log":
        rows = _read_candump_l(path, skipped)
        if rows is None:  # not candump -L: the other candump styles, through cantools
            skipped = {"error frames": 0, "remote frames": 0}
            rows = _read_candump_text(path, skipped)
    else:
        rows = _read_python_can(path, skipped)
    if not rows:
        raise InputError(path, "no CAN data frames in the log (empty or truncated file)")
    table = pd.DataFrame(rows, columns=FRAME_COLUMNS)
    _check_times(path, table)
    table.attrs["skipped"] = {k: v for k, v in skipped.items() if v}
    return table


def _select_channel(path: Path, table: pd.DataFrame, channel: str | None) -> pd.DataFrame:
    channels = sorted(set(table["channel"]))
    if channel is None:
        if len(channels) > 1:
            raise InputError(path, f"the log holds {len(channels)} channels ({', '.join(channels)}): choose the "
                                   "system's bus with --channel")
        return table
    if channel not in channels:
        raise InputError(path, f"no channel {channel!r} in the log (it holds {', '.join(channels)})")
    keep = (table["channel"] == channel).to_numpy()
    out = table[keep].reset_index(drop=True)
    out.attrs["skipped"] = dict(table.attrs.get("skipped", {}))
    if (~keep).any():
        out.attrs["skipped"]["other channels"] = int((~keep).sum())
    return out


def _check_times(path: Path, table: pd.DataFrame) -> None:
    t = table["t"].to_numpy(dtype=float)
    bad = ~np.isfinite(t) | (np.abs(t) > TIME_LIMIT)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(path, f"timestamp {float(t[i])!r} is not a time a logger writes (finite, within "
                               f"{TIME_LIMIT:.0e} s)", table["place"].iloc[i])


def _read_candump_l(path: Path, skipped: dict) -> list | None:
    """candump -L, strictly: every line a frame (an id of 3 or 8 hex digits, whole bytes), or the
    refusal naming the line. None: the first line is not candump -L at all."""
    rows = []
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            for line_no, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                m = CANDUMP_L.match(line)
                if m is None:
                    if not rows and not any(skipped.values()):
                        return None
                    raise InputError(path, f"not a candump frame: {line.strip()[:60]!r}", f"line {line_no}")
                row = _candump_frame(path, m, line_no, skipped)
                if row is not None:
                    rows.append(row)
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a text candump log: {exc}") from None
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc}") from None
    return rows


def _candump_frame(path: Path, m: re.Match, line_no: int, skipped: dict):
    place = f"line {line_no}"
    try:
        t = float(m["t"])
    except ValueError:
        raise InputError(path, f"not a timestamp: {m['t']!r}", place) from None
    ident, rest = m["id"], m["rest"]
    if len(ident) not in (3, 8):
        raise InputError(path, f"CAN id {ident!r} has {len(ident)} hex digits: candump writes 3 (11-bit) or 8 (29-bit)",
                         place)
    can_id, extended = int(ident, 16), len(ident) == 8
    if extended and can_id & CAN_ERR_FLAG:
        skipped["error frames"] += 1
        return None
    if extended and can_id > 0x1FFFFFFF or not extended and can_id > 0x7FF:
        raise InputError(path, f"CAN id {ident} is beyond {'29' if extended else '11'} bits", place)
    fd = rest.startswith("#")
    if fd:
        if len(rest) < 2:
            raise InputError(path, "CAN FD frame without its flags digit", place)
        rest = rest[2:]  # "##<flags><data>"
    elif rest.startswith(("R", "r")):
        skipped["remote frames"] += 1
        return None
    if len(rest) % 2:
        raise InputError(path, f"payload {rest!r} has an odd number of hex digits", place)
    try:
        data = bytes.fromhex(rest)
    except ValueError:
        raise InputError(path, f"payload {rest!r} is not hex", place) from None
    if len(data) > (64 if fd else 8):
        raise InputError(path, f"{len(data)} data bytes: a {'CAN FD' if fd else 'classic CAN'} frame has at most "
                               f"{64 if fd else 8}", place)
    return (t, can_id, extended, fd, data, place, m["channel"])


def _read_python_can(path: Path, skipped: dict) -> list:
    rows = []
    try:
        kwargs = {"relative_timestamp": True} if log_suffix(path) == ".asc" else {}
        reader = can.LogReader(str(path), **kwargs)
        for n, msg in enumerate(reader, start=1):
            if msg.is_error_frame:
                skipped["error frames"] += 1
                continue
            if msg.is_remote_frame:
                skipped["remote frames"] += 1
                continue
            rows.append((float(msg.timestamp), int(msg.arbitration_id), bool(msg.is_extended_id), bool(msg.is_fd),
                         bytes(msg.data), f"frame {n}", "" if msg.channel is None else str(msg.channel)))
    except Exception as exc:  # python-can raises ValueError, struct.error, BLFParseException, ...
        where = f"after frame {len(rows)}" if rows else "start of file"
        raise InputError(path, f"cannot read {path.suffix} log: {exc}", where) from None
    if log_suffix(path) == ".asc":
        _check_asc_end(path, len(rows))
    return rows


def _check_asc_end(path: Path, frames: int) -> None:
    """python-can skips a line it cannot parse; a file cut in the middle of a line must not pass
    as a shorter log. An ASC log ends with "End TriggerBlock"."""
    with open(path, "rb") as fh:
        fh.seek(0, 2)
        fh.seek(max(0, fh.tell() - 512))
        tail = fh.read().decode("latin-1").rstrip().splitlines()
    if tail and not tail[-1].strip().lower().startswith("end triggerblock"):
        raise InputError(path, f"the log ends in the middle (no 'End TriggerBlock' after frame {frames}): "
                               "truncated file?", f"after frame {frames}")


def _read_candump_text(path: Path, skipped: dict) -> list:
    """candump text in any of its timestamp styles; the first bad line is reported by number."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read: {exc}") from None
    rows = []
    # trailing blanks and lower-case hex are harmless warts of some loggers; cantools' patterns refuse them
    original = text.splitlines()
    text = "\n".join(line.rstrip().upper() for line in original)
    parser = cantools.logreader.Parser(io.StringIO(text), tz=dt.timezone.utc)
    for line_no, (line, frame) in enumerate(parser.iterlines(keep_unknowns=True), start=1):
        if not line.strip():
            continue
        if frame is None:
            shown = original[line_no - 1].strip()[:60]
            raise InputError(path, f"not a candump frame: {shown!r}", f"line {line_no}")
        if frame.is_remote_frame:
            skipped["remote frames"] += 1
            continue
        stamp = frame.timestamp
        if isinstance(stamp, dt.datetime):
            t = stamp.timestamp()
        elif isinstance(stamp, dt.timedelta):
            t = stamp.total_seconds()
        else:
            raise InputError(path, "candump line without a timestamp", f"line {line_no}")
        # these styles write an extended id with 8 hex digits, as -L does
        extended = bool(re.search(r"(?<![0-9A-F])[0-9A-F]{8}(?![0-9A-F])", line.split("[")[0].split("#")[0][-12:]))
        if extended and frame.frame_id & CAN_ERR_FLAG:
            skipped["error frames"] += 1
            continue
        rows.append((t, int(frame.frame_id), extended, False, frame.data, f"line {line_no}", str(frame.channel or "")))
    return rows


# --- writing ------------------------------------------------------------------------------

class _ReproducibleASCWriter(can.ASCWriter):
    """python-can's ASC writer stamps the header with the wall clock; use the log's own start."""

    def __init__(self, file, start: float, **kwargs):
        self._start = dt.datetime.fromtimestamp(start, tz=dt.timezone.utc)
        super().__init__(file, **kwargs)

    def _format_header_datetime(self, _ignored: dt.datetime) -> str:
        return super()._format_header_datetime(self._start)


def write_frames(frames: Iterable[tuple[int, int, bytes]], path: str | Path, target_suffix: str,
                 channel: str = "can0") -> None:
    """Write (t_us, can_id, data) frames to `path` in the format of `target_suffix`."""
    frames = list(frames)
    suffix = target_suffix.lower()
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        if suffix == ".log":
            writer = can.CanutilsLogWriter(fh, channel=channel)
        elif suffix == ".asc":
            writer = _ReproducibleASCWriter(fh, start=frames[0][0] * 1e-6 if frames else 0.0, channel=1)
        else:
            raise InputError(path, f"cannot write CAN log format {suffix!r} (use one of {', '.join(WRITE_SUFFIXES)})")
        for t_us, key, data in frames:  # key: the id, bit 31 set for a 29-bit one (can_codec.frame_key)
            writer.on_message_received(can.Message(timestamp=t_us * 1e-6, arbitration_id=key & 0x1FFFFFFF,
                                                   is_extended_id=bool(key & 0x80000000), data=data,
                                                   channel=channel if suffix == ".log" else 0,
                                                   is_rx=True))
        writer.stop()
