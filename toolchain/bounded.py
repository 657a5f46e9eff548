"""A log file's bytes as every reader takes them: decompressed where the suffix says so, and
bounded, so that no input makes idtool hold or churn through more than a log can be.

Two limits, each refused in one line naming the file and the place, within seconds:

- ``MAX_LINE_BYTES``: a line of a text log (candump, ASC, TRC, CSV) longer than this is no
  logger's line (a CAN FD candump line is under 200 bytes; a CSV of 200 signals a few kB). A
  file of NUL bytes or one endless line would otherwise be held whole by the line reader.
- ``MAX_BLANK_LINES``: as many blank lines in a row are no logger's either (a reader skips each,
  and a run of gigabytes would take minutes to skip).
- ``MAX_EXPANSION``: a compressed log that decompresses to more than this many times its
  compressed bytes so far (beyond ``EXPANSION_ALLOWANCE``) is a decompression bomb. Real logs
  compress 5 to 11 times (gzip, bzip2, xz -9 on the real CAN logs of ../shared).

A decompressor's failure is said with its own words (``cannot decompress: ...``). Nothing is
copied to a temporary file: the readers stream.
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import zlib
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["DECOMPRESSORS", "EXPANSION_ALLOWANCE", "MAX_BLANK_LINES", "MAX_EXPANSION", "MAX_LINE_BYTES", "BoundedLog",
           "open_log"]

# any format may come compressed: suffix -> the decompressing reader over the raw file
DECOMPRESSORS = {".gz": lambda raw: gzip.GzipFile(fileobj=raw, mode="rb"), ".bz2": lambda raw: bz2.BZ2File(raw, "rb"),
                 ".xz": lambda raw: lzma.LZMAFile(raw, "rb")}
MAX_LINE_BYTES = 1 << 20
MAX_BLANK_LINES = 1 << 16
MAX_EXPANSION = 50
EXPANSION_ALLOWANCE = 4 << 20  # what a small compressed file may expand to whatever its ratio
DECOMPRESS_ERRORS = (EOFError, OSError, lzma.LZMAError, zlib.error, gzip.BadGzipFile)
NEWLINE = ord("\n")
WHITE_SPACE = np.frombuffer(b" \t\r\x0b\x0c\n", np.uint8)  # what a blank line may hold


class BoundedLog(io.RawIOBase):
    """A log's content (decompressed where compressed) that refuses, as an InputError, a line
    beyond MAX_LINE_BYTES (when ``lines``) and an expansion beyond MAX_EXPANSION; it keeps the
    last TAIL_BYTES it gave (a format's end marker, checked without seeking back)."""

    TAIL_BYTES = 512

    def __init__(self, path: Path, lines: bool):
        super().__init__()
        self.path = path
        self.lines = lines
        self.raw = open(path, "rb")
        decompressor = DECOMPRESSORS.get(path.suffix.lower())
        self.stream = decompressor(self.raw) if decompressor else self.raw
        self.compressed = decompressor is not None
        self.given = 0  # bytes of content given
        self.line = 1  # the line being read (1-based)
        self.line_bytes = 0  # bytes of it so far
        self.blank = 0  # blank lines in a row before it
        self.partial_blank = True  # the line being read holds nothing but white space so far
        self.tail = b""

    def readable(self) -> bool:
        """Always: the content is read, never written."""
        return True

    def readinto(self, buffer) -> int:
        """Fills `buffer` with the next content, the bounds checked."""
        view = memoryview(buffer)
        try:
            n = self.stream.readinto(view)
        except DECOMPRESS_ERRORS as exc:
            if not self.compressed:
                raise InputError(self.path, f"cannot read: {exc}") from None
            why = str(exc) or type(exc).__name__
            raise InputError(self.path, f"cannot decompress: {why}", f"byte {self.given} of its content") from None
        if not n:
            return 0
        chunk = bytes(view[:n])
        self.given += n
        if self.compressed and self.given > MAX_EXPANSION * max(self.raw.tell(), 1) + EXPANSION_ALLOWANCE:
            raise InputError(self.path, f"decompresses to more than {MAX_EXPANSION} times its size ({self.given >> 20} MiB "
                                        f"from {self.raw.tell() >> 10} KiB so far): a decompression bomb, not a log",
                             f"byte {self.given} of its content")
        if self.lines:
            self._check_lines(chunk)
        self.tail = (self.tail + chunk[-self.TAIL_BYTES:])[-self.TAIL_BYTES:]  # not a copy of every read
        return n

    def _check_lines(self, chunk: bytes) -> None:
        """The lines this read ends or continues: none longer than MAX_LINE_BYTES, and no more
        than MAX_BLANK_LINES blank ones (empty or white space) in a row, counted across reads."""
        b = np.frombuffer(chunk, np.uint8)
        ends = np.flatnonzero(b == NEWLINE)
        if not ends.size:
            self.line_bytes += len(b)
            self.partial_blank &= not chunk.strip()
            if self.line_bytes > MAX_LINE_BYTES:
                self._refuse_line(self.line)
            return
        lengths = np.diff(ends, prepend=-1) - 1
        lengths[0] += self.line_bytes
        if lengths.max() > MAX_LINE_BYTES:
            self._refuse_line(self.line + int(np.argmax(lengths > MAX_LINE_BYTES)))
        if not chunk.strip():  # white space only: its lines continue the run (the first with what came before)
            run = self.blank + int(ends.size) if self.partial_blank else int(ends.size) - 1
            if run > MAX_BLANK_LINES:
                raise InputError(self.path, f"more than {MAX_BLANK_LINES} blank lines in a row: no logger writes "
                                            "them", f"line {self.line + int(ends.size) - run}")
            self.blank = run
        elif not any(b"\n" + bytes([w]) in chunk for w in WHITE_SPACE.tolist()):
            # every line after the first starts with a byte that is not white space (a logger's
            # chunk, as a rule): only the first, which the last read began, can be blank
            first_blank = self.partial_blank and not chunk[:ends[0]].strip()
            run = self.blank + 1 if first_blank else 0
            if run > MAX_BLANK_LINES:
                raise InputError(self.path, f"more than {MAX_BLANK_LINES} blank lines in a row: no logger writes "
                                            "them", f"line {self.line - run + 1}")
            self.blank = run if ends.size == 1 else 0
        else:
            self._check_blank_runs(b, ends)
        self.line += int(ends.size)
        self.line_bytes = len(b) - int(ends[-1]) - 1
        self.partial_blank = not chunk[ends[-1] + 1:].strip()
        if self.line_bytes > MAX_LINE_BYTES:
            self._refuse_line(self.line)

    def _check_blank_runs(self, b: np.ndarray, ends: np.ndarray) -> None:
        """The runs of blank lines in a read that holds some (the slow path of _check_lines)."""
        solid = ~np.isin(b, WHITE_SPACE)
        solid_before = np.concatenate([[0], np.cumsum(solid, dtype=np.int32)])  # solid bytes before each place
        starts = np.concatenate([[0], ends[:-1] + 1])
        blank = solid_before[ends] == solid_before[starts]
        blank[0] &= self.partial_blank
        index = np.arange(blank.size)
        last_solid = np.maximum.accumulate(np.where(blank, -1, index))
        run = np.where(blank, index - last_solid + np.where(last_solid < 0, self.blank, 0), 0)
        if run.max() > MAX_BLANK_LINES:
            first = int(np.argmax(run > MAX_BLANK_LINES))
            raise InputError(self.path, f"more than {MAX_BLANK_LINES} blank lines in a row: no logger writes them",
                             f"line {self.line + first - int(run[first]) + 1}")  # where the run began
        self.blank = int(run[-1])

    def _refuse_line(self, line: int) -> None:
        raise InputError(self.path, f"a line longer than {MAX_LINE_BYTES} bytes: no logger writes one (a binary file, "
                                    "or one line without end?)", f"line {line}")

    def close(self) -> None:
        """Closes the decompressor and the file."""
        if not self.closed:
            try:
                if self.stream is not self.raw:
                    self.stream.close()
            finally:
                self.raw.close()
        super().close()


def open_log(path: str | Path, text: bool = False, lines: bool = True):
    """A log's content, bounded (BoundedLog): binary, or with ``text`` UTF-8 text (undecodable
    bytes replaced, newlines as written). ``lines``: a line-based format (the line bound holds)."""
    path = Path(path)
    try:
        bounded = BoundedLog(path, lines)
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
    buffered = io.BufferedReader(bounded, 1 << 16)
    return io.TextIOWrapper(buffered, encoding="utf-8", errors="replace", newline="") if text else buffered
