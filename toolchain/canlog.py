"""Raw CAN logs: every frame as it appeared on the bus, read and written through python-can.

Reading gives a frame table (t in s, can_id, extended, fd, data); decoding and sampling are done by
:mod:`toolchain.logs`. Formats by suffix: candump ``-L`` ``.log`` (plain and ``-t`` candump text
too, through cantools' log parser), Vector ``.asc``, ``.blf``, PCAN ``.trc``, ASAM ``.mf4``.
Writing: ``.log`` and ``.asc``, with no wall-clock time in them so that a run is reproducible.
"""

from __future__ import annotations

import datetime as dt
import re
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd

from .bounded import DECOMPRESSORS, BoundedLog, open_log
from .can_codec import CAN_ERR_FLAG, CLASSIC_MAX_BYTES, EFF_FLAG, FD_MAX_BYTES
from .errors import InputError
from .pycan import blf, can, cantools, mf4_reader

__all__ = ["BLOCK_FRAMES", "CANDUMP_L", "CHUNK_BYTES", "COMPRESSED", "FRAME_COLUMNS", "READ_SUFFIXES", "TIME_LIMIT",
           "WRITE_SUFFIXES", "FrameBlock", "FrameStream", "candump_frame", "candump_l_columns", "is_can_log", "log_suffix",
           "open_text", "payload_matrix", "read_frames", "write_frames"]

READ_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".mf4", ".txt")
WRITE_SUFFIXES = (".log", ".asc")
COMPRESSED = tuple(DECOMPRESSORS)  # any format may come compressed (but MF4, read through its own index)


def log_suffix(path: str | Path) -> str:
    """A log's format suffix: its own, or the one before a compression suffix (.asc.gz: .asc)."""
    p = Path(path)
    if p.suffix.lower() in COMPRESSED:
        p = p.with_suffix("")
    return p.suffix.lower()


def open_text(path: str | Path):
    """A log's text, decompressed where its suffix says so, its lines bounded (bounded.open_log)."""
    return open_log(path, text=True)


def is_can_log(path: str | Path) -> bool:
    """Whether a path names a CAN log format idtool reads (by its suffix, compression included);
    otherwise the log is read as CSV.
    """
    return log_suffix(path) in READ_SUFFIXES


# --- reading ------------------------------------------------------------------------------

FRAME_COLUMNS = ["t", "can_id", "extended", "fd", "data", "place", "channel"]
TIME_LIMIT = 1e10  # s: a timestamp beyond this (the year 2286 in epoch seconds) is no logger's
CAN_RTR_FLAG = 0x40000000
# a 3-digit id above 0x7FF is no valid 11-bit id, but loggers write it (can0 FFF#...) and
# python-can and can-utils read it as written, a standard frame: so does idtool, and as no DBC
# message has it, the frame is skipped and counted as an unknown id (it aliases no 29-bit key)
MAX_STANDARD_KEY = 0xFFF
# candump -L: "(1436509052.249713) can0 110#0000", "... 12345678#R", "... 110##1AABB" (CAN FD), "... 110#00 R"
CANDUMP_L = re.compile(r"\((?P<t>[^)]*)\)\s+(?P<channel>\S+)\s+(?P<id>[0-9A-Fa-f]+)#(?P<rest>\S*)(?:\s+[RT])?\s*$")


BLOCK_FRAMES = 1 << 16  # frames per block of a streamed read: memory bounded by this, not by the log


@dataclass
class FrameBlock:
    """A run of a log's frames, in file order: each frame's time (s), key (can_codec.frame_key),
    whether it is CAN FD, its payload (a row of `payload`, its first `length` bytes), and where
    it is in the file (`unit` `number`)."""

    t: np.ndarray
    key: np.ndarray
    fd: np.ndarray
    payload: np.ndarray  # (frames, 8 or 64) uint8, zero past each frame's length
    length: np.ndarray
    number: np.ndarray
    unit: str

    def __len__(self) -> int:
        return len(self.t)

    def place(self, i: int) -> str:
        """Where frame i stood in its log (line or record number), for error messages."""
        return f"{self.unit} {int(self.number[i])}"

    def data(self, i: int) -> bytes:
        """Frame i's payload, its length as logged."""
        return self.payload[i, :self.length[i]].tobytes()

    def take(self, rows) -> FrameBlock:
        """The block of the frames at `rows` (a mask or indices)."""
        return FrameBlock(self.t[rows], self.key[rows], self.fd[rows], self.payload[rows], self.length[rows],
                          self.number[rows], self.unit)


def payload_matrix(data: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Payloads as FrameBlock holds them: (rows of 8 bytes, or 64 where one is longer, lengths)."""
    length = np.fromiter(map(len, data), np.int64, len(data))
    width = CLASSIC_MAX_BYTES if not length.size or length.max() <= CLASSIC_MAX_BYTES else FD_MAX_BYTES
    joined = b"".join(d.ljust(width, b"\0") for d in data)
    return np.frombuffer(joined, np.uint8).reshape(len(data), width).copy(), length


class FrameStream:
    """A CAN log's data frames as FrameBlocks of at most `block_frames` frames, read as the file
    is, so that memory does not grow with the log. Error and remote frames, and frames of other
    channels than `channel`, are left out and counted in `skipped` (known once iterated); with
    `keep_errors` an error frame is kept, its key CAN_ERR_FLAG | its error class (what detect's
    timing residuals count). A log of
    several channels needs `channel`; a timestamp that is not finite or beyond TIME_LIMIT is
    refused by place. A compressed log (.gz, .bz2, .xz after the format's suffix) is read as its
    content. `read_frames` gives the same frames as one table."""

    def __init__(self, path: str | Path, channel: str | None = None, block_frames: int = BLOCK_FRAMES,
                 keep_errors: bool = False):
        self.path = Path(path)
        self.channel = channel
        self.keep_errors = keep_errors
        self.block_frames = block_frames
        self.skipped: dict[str, int] = {}
        self.channels: set[str] = set()
        self.frames = 0
        if self.path.is_dir():
            raise InputError(self.path, "is a directory, not a log file")
        if not self.path.is_file():
            raise InputError(self.path, "no such file")
        self.suffix = log_suffix(self.path)
        if self.suffix not in READ_SUFFIXES:
            raise InputError(self.path, f"unknown log format {self.suffix or '(no suffix)'!r} (CAN logs: "
                                        f"{', '.join(READ_SUFFIXES)}, each optionally {', '.join(COMPRESSED)}; or .csv)")

    def __iter__(self):
        counts = {"error frames": 0, "remote frames": 0, "other channels": 0}
        self.skipped, self.channels, self.frames = {}, set(), 0
        batches = self._batches(counts)
        while True:
            batch = next(batches, None)  # a decompressor's failure is bounded.BoundedLog's InputError
            if batch is None:
                break
            block, channels = batch
            kept = self._select_channel(block, channels, batches, counts)
            if kept is None:
                continue
            block = kept
            _check_times(self.path, block)
            for at in range(0, len(block), self.block_frames):
                piece = block if len(block) <= self.block_frames else block.take(slice(at, at + self.block_frames))
                self.frames += len(piece)
                yield piece
        if self.frames == 0:
            if self.channel is not None and self.channels and self.channel not in self.channels:
                raise InputError(self.path, f"no channel {self.channel!r} in the log (it holds "
                                            f"{', '.join(sorted(self.channels))})")
            raise InputError(self.path, "no CAN data frames in the log (empty or truncated file)")
        self.skipped = {k: v for k, v in counts.items() if v}

    def _select_channel(self, block: FrameBlock, channels, batches, counts: dict) -> FrameBlock | None:
        """The frames of the chosen channel (all where the log has one); `channels` is the
        batch's one channel (a str) or each frame's."""
        names = {channels} if isinstance(channels, str) else set(channels)
        if names - self.channels:
            self.channels |= names
            if self.channel is None and len(self.channels) > 1:
                for _, more in batches:  # the refusal names every channel: the rest read for that
                    self.channels |= {more} if isinstance(more, str) else set(more)
                found = sorted(self.channels)
                raise InputError(self.path, f"the log holds {len(found)} channels ({', '.join(found)}): choose "
                                            "the system's bus with --channel")
        if self.channel is None or names == {self.channel}:
            return block
        keep = np.array([c == self.channel for c in channels], bool) if not isinstance(channels, str) else \
            np.zeros(len(block), bool)
        counts["other channels"] += int((~keep).sum())
        return block.take(keep) if keep.any() else None

    def _batches(self, counts: dict):
        """(FrameBlock, channel or channels) over the log, in file order."""
        if self.suffix in (".log", ".txt"):
            if self.suffix == ".log":
                batches = _candump_l_batches(self.path, counts, self.block_frames, self.keep_errors)
                first = next(batches, None)
                if first is not _NOT_CANDUMP_L:
                    if first is not None:
                        yield first
                    yield from batches
                    return
                counts.update({"error frames": 0, "remote frames": 0})
            yield from _batched(_candump_text_rows(self.path, counts, self.keep_errors), "line", self.block_frames)
            return
        yield from _batched(_python_can_rows(self.path, counts, self.keep_errors), "frame", self.block_frames)


def _batched(rows, unit: str, size: int):
    """(t, key, fd, data, number, channel) rows as (FrameBlock, channels) of `size` rows."""
    chunk = []
    for row in rows:
        chunk.append(row)
        if len(chunk) >= size:
            yield _rows_block(chunk, unit)
            chunk = []
    if chunk:
        yield _rows_block(chunk, unit)


def _rows_block(rows: list[tuple], unit: str):
    t, key, fd, data, number, channels = zip(*rows)
    payload, length = payload_matrix(list(data))
    block = FrameBlock(np.array(t, dtype=float), np.array(key, dtype=np.int64), np.array(fd, dtype=bool), payload,
                       length, np.array(number, dtype=np.int64), unit)
    return block, list(channels)


def _check_times(path: Path, block: FrameBlock) -> None:
    bad = ~np.isfinite(block.t) | (np.abs(block.t) > TIME_LIMIT)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(path, f"timestamp {float(block.t[i])!r} is not a time a logger writes (finite, within "
                               f"{TIME_LIMIT:.0e} s)", block.place(i))


def read_frames(path: str | Path, channel: str | None = None) -> pd.DataFrame:
    """Frame table of a CAN log: columns t (s), can_id (without flags), extended, fd, data
    (bytes), place (for messages), channel; what FrameStream reads, as one table, with its
    skipped frames counted in attrs["skipped"]. Holds every frame: for long logs, FrameStream."""
    stream = FrameStream(path, channel)
    blocks = list(stream)
    key = np.concatenate([b.key for b in blocks])
    table = pd.DataFrame({
        "t": np.concatenate([b.t for b in blocks]),
        "can_id": key & 0x1FFFFFFF,
        "extended": (key & EFF_FLAG) != 0,
        "fd": np.concatenate([b.fd for b in blocks]),
        "data": [b.data(i) for b in blocks for i in range(len(b))],
        "place": [f"{b.unit} {n}" for b in blocks for n in b.number.tolist()],
        "channel": channel if channel is not None else next(iter(stream.channels)),
    })
    table.attrs["skipped"] = dict(stream.skipped)
    return table


_NOT_CANDUMP_L = object()  # _candump_l_batches' first item when the file is some other candump style
CHUNK_BYTES = 1 << 21  # candump -L is read in chunks of whole lines of about this size


def _candump_l_batches(path: Path, counts: dict, block_frames: int, keep_errors: bool = False):
    """candump -L, strictly: every line a frame (an id of 3 or 8 hex digits, whole bytes), or the
    refusal naming the line. A chunk of plain lines is parsed as arrays (candump_l_columns);
    one with anything else (blank lines, CAN FD, remote or error frames, several channels, a bad
    line) line by line. Yields _NOT_CANDUMP_L first when the first line is no candump -L."""
    line_base, carry, first = 0, b"", True
    size = max(256, min(CHUNK_BYTES, block_frames * 40))
    try:
        with open_log(path) as fh:
            while True:
                more = fh.read(size)
                text = carry + more
                if more:
                    cut = text.rfind(b"\n") + 1
                    if cut == 0:
                        carry = text
                        continue
                    text, carry = text[:cut], text[cut:]
                elif not text:
                    break
                else:
                    carry = b""
                    if not text.endswith(b"\n"):
                        text += b"\n"
                columns = candump_l_columns(text)
                if columns is not None:
                    t, key, payload, length, channel = columns
                    n = len(t)
                    yield (FrameBlock(t, key, np.zeros(n, bool), payload, length,
                                      np.arange(line_base + 1, line_base + n + 1, dtype=np.int64), "line"), channel)
                    line_base += n
                else:
                    rows = list(_candump_l_lines(path, text, line_base, counts, first, keep_errors))
                    if rows and rows[0] is _NOT_CANDUMP_L:
                        yield _NOT_CANDUMP_L
                        return
                    yield from _batched(rows, "line", block_frames)
                    line_base += text.count(b"\n")
                first = False
                if not more:
                    break
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc}") from None


def _candump_l_lines(path: Path, text: bytes, line_base: int, counts: dict, first: bool, keep_errors: bool = False):
    """A chunk of candump -L line by line, with its refusals by line."""
    try:
        lines = text.decode("utf-8").split("\n")[:-1]
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a text candump log: {exc}") from None
    seen = not first
    for line_no, line in enumerate(lines, start=line_base + 1):
        if not line or line.isspace():  # blank lines (a run of them costs no regex)
            continue
        m = CANDUMP_L.match(line)
        if m is None:
            if not seen:
                yield _NOT_CANDUMP_L
                return
            raise InputError(path, f"not a candump frame: {line.strip()[:60]!r}", f"line {line_no}")
        seen = True
        row = candump_frame(path, m, line_no, counts, keep_errors)
        if row is not None:
            yield row


def _lookup(chars: bytes, values) -> np.ndarray:
    """A byte's value, 255 for a byte that has none."""
    table = np.full(256, 255, np.uint8)
    table[np.frombuffer(chars, np.uint8)] = values
    return table


_NIBBLE = _lookup(b"0123456789abcdefABCDEF", list(range(16)) + list(range(10, 16)))
_DIGIT = _lookup(b"0123456789", range(10))
_SECONDS_DIGITS, _FRACTION_DIGITS = 12, 6  # "(1436509052.249713)": epoch time has 10 digits, candump 6 decimals
_LAST = np.arange(8)[None, :] >= 8 - np.arange(9)[:, None]  # [k]: the last k of 8 places
_FIRST = np.arange(16)[None, :] < np.arange(17)[:, None]  # [k]: the first k of 16 places


def candump_l_columns(chunk: bytes):
    """The frames of whole lines of candump -L, parsed as arrays: (t, key, payload (n, 8),
    length, channel), where every line is a plain one: "(<s>.<6 digits>) <channel>
    <3 or 8 hex digits>#<up to 16 hex digits>", then nothing or " R" / " T" (and "\\r"), all of
    one channel, no error frame. None when any line is not: the line-by-line reader then reads
    the chunk, or refuses it by place. The time is float() of its text: (seconds * 10^6 +
    fraction) / 10^6, one correctly rounded division of exact integers."""
    b = np.frombuffer(chunk, np.uint8)
    ends = np.flatnonzero(b == 10)
    n = len(ends)
    if n == 0 or ends[-1] != len(b) - 1:
        return None
    starts = np.empty(n, np.int64)
    starts[0], starts[1:] = 0, ends[:-1] + 1
    close = np.flatnonzero(b == 41)  # ")"
    hashes = np.flatnonzero(b == 35)  # "#"
    if len(close) != n or len(hashes) != n:
        return None
    cr = (b[ends - 1] == 13).astype(np.int64)
    stop = ends - cr  # after the line's last character, trailing blanks (a harmless wart) left out
    while True:
        blank = (b[stop - 1] == 32) & (stop > hashes + 1)
        if not blank.any():
            break
        stop -= blank
    flagged = (b[stop - 2] == 32) & ((b[stop - 1] == 82) | (b[stop - 1] == 84))  # " R" / " T"
    data_end = stop - 2 * flagged
    channel = bytes(b[close[0] + 2:hashes[0]]).split(b" ")[0]
    id_from = close + 3 + len(channel)
    id_len = hashes - id_from
    digits = data_end - hashes - 1
    if not ((b[starts] == 40).all() and (close > starts).all() and (hashes > close).all() and (hashes < ends).all()
            and (b[close + 1] == 32).all() and (b[id_from - 1] == 32).all()
            and ((id_len == 3) | (id_len == 8)).all() and (digits >= 0).all() and (digits <= 16).all()
            and not (digits % 2).any()):
        return None
    for j, c in enumerate(channel):
        if not (b[close + 2 + j] == c).all():
            return None
    padded = np.concatenate([np.zeros(_SECONDS_DIGITS + 1, np.uint8), b, np.zeros(32, np.uint8)])
    rows = np.lib.stride_tricks.sliding_window_view(padded, 32)
    base = _SECONDS_DIGITS + 1  # padded's offset of b
    std = id_len == 3
    width = 3 if std.all() else 8
    nib = _NIBBLE[rows[hashes + base - width, :width]]
    use = _LAST[id_len][:, 8 - width:]
    if (use & (nib == 255)).any():
        return None
    nib = nib * use
    key = np.zeros(n, np.int64)
    for j in range(width):
        key = (key << 4) | nib[:, j]
    if (key > np.where(std, MAX_STANDARD_KEY, 0x1FFFFFFF)).any():
        return None  # beyond 29 bits, or an error frame's flag: the line-by-line reader says or counts
    # payload
    length = digits // 2
    width = int(digits.max())
    payload = np.zeros((n, 8), np.uint8)
    if width:
        nib = _NIBBLE[rows[hashes + base + 1, :width]]
        inside = _FIRST[digits][:, :width]
        if (inside & (nib == 255)).any():
            return None
        nib = nib * inside
        payload[:, :width // 2] = (nib[:, 0::2] << 4) | nib[:, 1::2]
    # time
    dot = close - _FRACTION_DIGITS - 1
    int_len = dot - starts - 1
    if not ((b[dot] == 46).all() and (int_len >= 1).all() and (int_len <= _SECONDS_DIGITS).all()):
        return None
    widest = int(int_len.max())
    seconds = _DIGIT[rows[dot + base - widest, :widest]]  # right-aligned on the dot, shorter ones masked
    fraction = _DIGIT[rows[dot + base + 1, :_FRACTION_DIGITS]]
    use = np.arange(widest)[None, :] >= (widest - int_len)[:, None]
    if (use & (seconds == 255)).any() or (fraction == 255).any():
        return None
    micro = np.zeros(n, np.int64)
    for column in list((seconds * use).T) + list(fraction.T):  # Horner's rule over the digits
        micro = micro * 10 + column
    t = micro / 1e6  # one correctly rounded division of exact integers: float() of the text
    key = np.where(std, key, key | 0x80000000)
    return t, key, payload.astype(np.uint8), length, channel.decode("utf-8", "replace")


def _is_hex(text: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in text)


def candump_frame(path: Path, m: re.Match, line_no: int, counts: dict, keep_errors: bool = False):
    """One candump line's frame from its match (id, flags, payload), or None for a line skipped
    and counted in `counts` (a remote frame; an error frame unless `keep_errors`); a malformed one
    names the line."""
    ident, rest = m["id"], m["rest"]
    n_id = len(ident)
    if n_id == 3 and not rest.startswith(("#", "R", "r")) and not len(rest) % 2 and len(rest) <= 16:
        try:  # the common frame, checked with fewer steps: a classic 11-bit data frame
            can_id = int(ident, 16)
            if can_id <= MAX_STANDARD_KEY:
                return (float(m["t"]), can_id, False, bytes.fromhex(rest), line_no, m["channel"])
        except ValueError:
            pass  # the full checks below say what is wrong
    place = f"line {line_no}"
    try:
        t = float(m["t"])
    except ValueError:
        raise InputError(path, f"not a timestamp: {m['t']!r}", place) from None
    if n_id not in (3, 8):
        raise InputError(path, f"CAN id {ident!r} has {n_id} hex digits: candump writes 3 (11-bit) or 8 (29-bit)",
                         place)
    can_id, extended = int(ident, 16), n_id == 8
    if extended and can_id & CAN_ERR_FLAG:
        if keep_errors:
            data = bytes.fromhex(rest) if rest and not len(rest) % 2 and len(rest) <= 16 and _is_hex(rest) else b""
            return (t, CAN_ERR_FLAG | (can_id & 0x1FFFFFFF), False, data, line_no, m["channel"])
        counts["error frames"] += 1
        return None
    if extended and can_id > 0x1FFFFFFF:
        raise InputError(path, f"CAN id {ident} is beyond 29 bits", place)
    fd = rest.startswith("#")
    if fd:
        if len(rest) < 2:
            raise InputError(path, "CAN FD frame without its flags digit", place)
        rest = rest[2:]  # "##<flags><data>"
    elif rest.startswith(("R", "r")):
        counts["remote frames"] += 1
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
    return (t, can_id | EFF_FLAG if extended else can_id, fd, data, line_no, m["channel"])


MAX_BLF_CONTAINER = 16 << 20  # bytes a BLF log container may inflate to (Vector's loggers write 128 kB ones)


class BoundedBLFReader(can.BLFReader):
    """python-can's BLF reader with what it holds bounded: a log container (zlib) inflates to at
    most MAX_BLF_CONTAINER bytes, and an object left over between containers to no more (a zlib
    bomb inside a BLF, or an object header claiming gigabytes, would otherwise be held whole).
    The loop is python-can's own (BLFReader.__iter__), the inflation bounded; past a bound a
    ValueError, which _python_can_rows names by file and frame."""

    def __iter__(self):
        """The log's messages, as BLFReader yields them; a ValueError past a bound."""
        header = blf.OBJ_HEADER_BASE_STRUCT
        while True:
            data = self.file.read(header.size)
            if not data:
                break
            signature, _, _, obj_size, obj_type = header.unpack(data)
            if signature != b"LOBJ":
                raise blf.BLFParseError()
            obj_data = self.file.read(obj_size - header.size)
            self.file.read(obj_size % 4)
            if obj_type != blf.LOG_CONTAINER:
                continue
            method, _ = blf.LOG_CONTAINER_STRUCT.unpack_from(obj_data)
            container = obj_data[blf.LOG_CONTAINER_STRUCT.size:]
            if method == blf.ZLIB_DEFLATE:
                inflate = zlib.decompressobj()
                container = inflate.decompress(container, MAX_BLF_CONTAINER)
                if inflate.unconsumed_tail:  # said with the file and place by _python_can_rows
                    raise ValueError(f"a log container inflates beyond {MAX_BLF_CONTAINER >> 20} MiB: a zlib bomb, "
                                     "not a logger's container (128 kB)")
            elif method != blf.NO_COMPRESSION:
                continue  # python-can skips an unknown compression too (with a warning)
            if len(self._tail) > MAX_BLF_CONTAINER:
                raise ValueError(f"an object spans more than {MAX_BLF_CONTAINER >> 20} MiB of containers: not a "
                                 "logger's object")
            yield from self._parse_container(container)
        self.stop()


PYTHON_CAN_READERS = {".asc": (can.ASCReader, True), ".trc": (can.TRCReader, True), ".blf": (BoundedBLFReader, False),
                      ".mf4": (mf4_reader, False)}  # suffix: (python-can's reader or, for MF4, what loads it; a text format)


def _python_can_reader(path: Path):
    """python-can's reader of the log's format, on its content as bounded.open_log streams it; an
    MF4 file is read through its own index, so from the file itself (a compressed one is refused)."""
    suffix = log_suffix(path)
    reader, text = PYTHON_CAN_READERS[suffix]
    if suffix == ".mf4":
        if path.suffix.lower() in COMPRESSED:
            raise InputError(path, "an MF4 log is read through its own index, which a compressed file hides: "
                                   "decompress it first (MF4 compresses its data blocks itself)")
        return reader()(str(path)), None
    stream = open_log(path, text=text, lines=text)
    bounded = (stream.buffer if text else stream).raw
    return reader(stream, **({"relative_timestamp": True} if suffix == ".asc" else {})), bounded


def _python_can_rows(path: Path, counts: dict, keep_errors: bool = False):
    """python-can's reader of the format, frame by frame; errors name the file."""
    n, reader, bounded = 0, None, None
    try:
        reader, bounded = _python_can_reader(path)
        for n, msg in enumerate(reader, start=1):
            if msg.is_error_frame:
                if keep_errors:
                    yield (float(msg.timestamp), CAN_ERR_FLAG | (int(msg.arbitration_id) & 0x1FFFFFFF), False,
                           bytes(msg.data)[:8], n, "" if msg.channel is None else str(msg.channel))
                else:
                    counts["error frames"] += 1
                continue
            if msg.is_remote_frame:
                counts["remote frames"] += 1
                continue
            key = int(msg.arbitration_id) | EFF_FLAG if msg.is_extended_id else int(msg.arbitration_id)
            yield (float(msg.timestamp), key, bool(msg.is_fd), bytes(msg.data), n,
                   "" if msg.channel is None else str(msg.channel))
    except InputError:
        raise
    except Exception as exc:  # python-can raises ValueError, struct.error, BLFParseException, ...
        where = f"after frame {n}" if n else "start of file"
        raise InputError(path, f"cannot read {log_suffix(path)} log: {str(exc) or type(exc).__name__}", where) from None
    finally:
        if reader is not None:
            reader.stop()
    if log_suffix(path) == ".asc":
        _check_asc_end(path, bounded, n)


def _check_asc_end(path: Path, bounded: BoundedLog, frames: int) -> None:
    """python-can skips a line it cannot parse; a file cut in the middle of a line must not pass
    as a shorter log. An ASC log ends with "End TriggerBlock" (in the content's last bytes)."""
    tail = bounded.tail.decode("latin-1").rstrip().splitlines()
    if tail and not tail[-1].strip().lower().startswith("end triggerblock"):
        raise InputError(path, f"the log ends in the middle (no 'End TriggerBlock' after frame {frames}): "
                               "truncated file?", f"after frame {frames}")


class _CleanedLines:
    """A text stream's lines as cantools' parser reads them (readline), rid of the harmless warts
    its patterns refuse (trailing blanks, lower-case hex); `original` is the last line as written."""

    def __init__(self, fh):
        self.fh, self.original = fh, ""

    def readline(self) -> str:
        self.original = self.fh.readline()
        return self.original.rstrip().upper() + "\n" if self.original else ""


def _candump_text_rows(path: Path, counts: dict, keep_errors: bool = False):
    """candump text in any of its timestamp styles, through cantools' parser; the first bad line
    is reported by number."""
    try:
        with open_log(path, text=True) as fh:
            cleaned = _CleanedLines(fh)
            parser = cantools.logreader.Parser(cleaned, tz=dt.timezone.utc)
            for line_no, (line, frame) in enumerate(parser.iterlines(keep_unknowns=True), start=1):
                if not line.strip():
                    continue
                if frame is None:
                    raise InputError(path, f"not a candump frame: {cleaned.original.strip()[:60]!r}", f"line {line_no}")
                if frame.is_remote_frame:
                    counts["remote frames"] += 1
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
                    if keep_errors:
                        yield (t, CAN_ERR_FLAG | (int(frame.frame_id) & 0x1FFFFFFF), False, bytes(frame.data)[:8],
                               line_no, str(frame.channel or ""))
                    else:
                        counts["error frames"] += 1
                    continue
                key = int(frame.frame_id) | EFF_FLAG if extended else int(frame.frame_id)
                yield (t, key, False, bytes(frame.data), line_no, str(frame.channel or ""))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read: {exc}") from None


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
        for t_us, key, data in frames:  # key: the id, bit 31 set for a 29-bit one (can_codec.frame_key);
            # CAN_ERR_FLAG set: an error frame (the testbed's bus-off)
            writer.on_message_received(can.Message(timestamp=t_us * 1e-6, arbitration_id=key & 0x1FFFFFFF,
                                                   is_extended_id=bool(key & 0x80000000), data=data,
                                                   is_error_frame=bool(key & CAN_ERR_FLAG),
                                                   channel=channel if suffix == ".log" else 0,
                                                   is_rx=True))
        writer.stop()
