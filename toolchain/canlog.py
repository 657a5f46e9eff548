"""Raw CAN logs: every frame as it appeared on the bus, read and written through python-can.

Reading gives a frame table (t in s, can_id, data); decoding and sampling are done by
:mod:`toolchain.logs`. Formats by suffix: candump ``-L`` ``.log`` (plain and ``-t`` candump text
too, through cantools' log parser), Vector ``.asc``, ``.blf``, PCAN ``.trc``, ASAM ``.mf4``.
Writing: ``.log`` and ``.asc``, with no wall-clock time in them so that a run is reproducible.
"""

from __future__ import annotations

import datetime as dt
import io
from pathlib import Path
from typing import Iterable

import can
import cantools
import pandas as pd

from .errors import InputError

READ_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".mf4", ".txt")
WRITE_SUFFIXES = (".log", ".asc")


def is_can_log(path: str | Path) -> bool:
    return Path(path).suffix.lower() in READ_SUFFIXES


# --- reading ------------------------------------------------------------------------------

def read_frames(path: str | Path) -> pd.DataFrame:
    """Frame table of a CAN log: columns t (s), can_id, data (bytes); data frames only."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix not in READ_SUFFIXES:
        raise InputError(path, f"unknown log format {suffix!r} (CAN logs: {', '.join(READ_SUFFIXES)}; or .csv)")
    if suffix == ".txt":
        rows = _read_candump_text(path)
    elif suffix == ".log":
        try:  # candump -L through python-can is the fast path ...
            rows = _read_python_can(path)
        except InputError:  # ... other candump styles, and exact line numbers for errors, through cantools
            rows = _read_candump_text(path)
    else:
        rows = _read_python_can(path)
    if not rows:
        raise InputError(path, "no CAN data frames in the log (empty or truncated file)")
    return pd.DataFrame(rows, columns=["t", "can_id", "data", "place"])


def _read_python_can(path: Path) -> list[tuple[float, int, bytes, str]]:
    rows = []
    try:
        kwargs = {"relative_timestamp": True} if path.suffix.lower() == ".asc" else {}
        reader = can.LogReader(str(path), **kwargs)
        for n, msg in enumerate(reader, start=1):
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            rows.append((float(msg.timestamp), int(msg.arbitration_id), bytes(msg.data), f"frame {n}"))
    except Exception as exc:  # python-can raises ValueError, struct.error, BLFParseException, ...
        where = f"after frame {len(rows)}" if rows else "start of file"
        raise InputError(path, f"cannot read {path.suffix} log: {exc}", where) from None
    return rows


def _read_candump_text(path: Path) -> list[tuple[float, int, bytes, str]]:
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
            continue
        stamp = frame.timestamp
        if isinstance(stamp, dt.datetime):
            t = stamp.timestamp()
        elif isinstance(stamp, dt.timedelta):
            t = stamp.total_seconds()
        else:
            raise InputError(path, "candump line without a timestamp", f"line {line_no}")
        rows.append((t, int(frame.frame_id), frame.data, f"line {line_no}"))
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
        for t_us, can_id, data in frames:
            writer.on_message_received(can.Message(timestamp=t_us * 1e-6, arbitration_id=can_id,
                                                   is_extended_id=can_id > 0x7FF, data=data,
                                                   channel=channel if suffix == ".log" else 0,
                                                   is_rx=True))
        writer.stop()
